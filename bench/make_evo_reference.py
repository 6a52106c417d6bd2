#!/usr/bin/env python3
"""Regenerates tests/data/evo_reference.json: evo 1.38.1's own numbers for slamopt's parity tests.

Every case is run through the real `evo_ape` / `evo_rpe` command line with `--save_results`;
the zip is read back (stats, error_array, alignment_transformation_sim3, title). Cases are
described once, in structured form, and turned into both evo's and slamopt's flags, so the
Rust tests (tests/eval_parity.rs) replay exactly what evo ran.

Usage:
    pip install evo==1.38.1           # or a venv; EVO_BIN=<dir holding evo_ape> to choose one
    SLAMOPT_DATA=../shared/data python3 bench/make_evo_reference.py
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

CRATE = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("SLAMOPT_DATA", CRATE.parent / "shared" / "data")).resolve()
OUT = CRATE / "tests" / "data" / "evo_reference.json"
EVO_BIN = os.environ.get("EVO_BIN")


def tool(name):
    path = Path(EVO_BIN) / name if EVO_BIN else shutil.which(name)
    if not path or not Path(path).exists():
        sys.exit(f"{name} not found: pip install evo==1.38.1 or set EVO_BIN")
    return str(path)


EVO = "trajectories/evo/"
TUM = "tum/"

# (name, tool, format, ref, est, options, keep per-pose errors)
# options: align, scale, origin, relation, n_to_align, t_max_diff, t_offset,
#          delta, delta_unit, delta_tol, all_pairs, pairs_from_reference
CASES = []


def case(name, kind, fmt, ref, est, keep_errors=False, **options):
    CASES.append(dict(name=name, tool=kind, format=fmt, ref=ref, est=est,
                      keep_errors=keep_errors, options=options))


fr2_gt, fr2_orb = EVO + "fr2_desk_groundtruth.txt", EVO + "fr2_desk_ORB.txt"
fr2_kf = EVO + "fr2_desk_ORB_kf_mono.txt"
rpy_gt = TUM + "rgbd_dataset_freiburg1_rpy/groundtruth.txt"
rpy_est = TUM + "fr1_rpy_first100_dvo_estimate.txt"
kitti_gt = EVO + "KITTI_00_gt.txt"
xyz_gt = EVO + "freiburg1_xyz-groundtruth.txt"

# The documented fr2_desk and fr1_rpy rows (docs/evaluation-and-formats.md §2.2), at full precision.
case("fr2_desk_orb", "ape", "tum", fr2_gt, fr2_orb)
case("fr2_desk_orb_a", "ape", "tum", fr2_gt, fr2_orb, True, align=True)
case("fr2_desk_orb_s", "ape", "tum", fr2_gt, fr2_orb, scale=True)
case("fr2_desk_orb_as", "ape", "tum", fr2_gt, fr2_orb, align=True, scale=True)
case("fr2_desk_kf_mono", "ape", "tum", fr2_gt, fr2_kf)
case("fr2_desk_kf_mono_a", "ape", "tum", fr2_gt, fr2_kf, align=True)
case("fr2_desk_kf_mono_as", "ape", "tum", fr2_gt, fr2_kf, True, align=True, scale=True)
case("fr2_desk_orb_a_full", "ape", "tum", fr2_gt, fr2_orb, align=True, relation="full")
case("fr2_desk_orb_a_rot_part", "ape", "tum", fr2_gt, fr2_orb, align=True, relation="rot_part")
case("fr2_desk_orb_a_angle_deg", "ape", "tum", fr2_gt, fr2_orb, True, align=True,
     relation="angle_deg")
case("fr2_desk_orb_a_angle_rad", "ape", "tum", fr2_gt, fr2_orb, align=True, relation="angle_rad")
case("fr2_desk_orb_a_n100", "ape", "tum", fr2_gt, fr2_orb, align=True, n_to_align=100)
case("fr2_desk_orb_a_tmax002", "ape", "tum", fr2_gt, fr2_orb, align=True, t_max_diff=0.02)
case("fr2_desk_orb_a_toffset001", "ape", "tum", fr2_gt, fr2_orb, align=True, t_offset=0.01)
case("fr2_desk_orb_origin", "ape", "tum", fr2_gt, fr2_orb, origin=True)
case("fr1_rpy_dvo", "ape", "tum", rpy_gt, rpy_est)
case("fr1_rpy_dvo_a", "ape", "tum", rpy_gt, rpy_est, True, align=True)
case("fr1_rpy_dvo_as", "ape", "tum", rpy_gt, rpy_est, align=True, scale=True)

# The other evo files: KITTI 00 (index-matched), EuRoC V1_02 (csv vs TUM), fr1_xyz.
for est in ("ORB", "SPTAM"):
    e = EVO + f"KITTI_00_{est}.txt"
    k = est.lower()
    case(f"kitti00_{k}", "ape", "kitti", kitti_gt, e)
    case(f"kitti00_{k}_a", "ape", "kitti", kitti_gt, e, est == "ORB", align=True)
    case(f"kitti00_{k}_as", "ape", "kitti", kitti_gt, e, align=True, scale=True)
    case(f"kitti00_{k}_a_angle_deg", "ape", "kitti", kitti_gt, e, align=True, relation="angle_deg")
    case(f"kitti00_{k}_a_full", "ape", "kitti", kitti_gt, e, align=True, relation="full")
    case(f"kitti00_{k}_origin", "ape", "kitti", kitti_gt, e, origin=True)
    case(f"kitti00_{k}_rpe", "rpe", "kitti", kitti_gt, e, est == "ORB")
    case(f"kitti00_{k}_rpe_d100m", "rpe", "kitti", kitti_gt, e, align=True, delta=100.0,
         delta_unit="m")
    case(f"kitti00_{k}_rpe_d10f_all_angle", "rpe", "kitti", kitti_gt, e, delta=10,
         all_pairs=True, relation="angle_deg")
    case(f"kitti00_{k}_rpe_d50m_all", "rpe", "kitti", kitti_gt, e, align=True, delta=50.0,
         delta_unit="m", all_pairs=True)

v102_gt, v102 = EVO + "V102_groundtruth.csv", EVO + "V102.txt"
case("v102", "ape", "euroc", v102_gt, v102)
case("v102_a", "ape", "euroc", v102_gt, v102, True, align=True)
case("v102_as", "ape", "euroc", v102_gt, v102, align=True, scale=True)
case("v102_a_rot_part", "ape", "euroc", v102_gt, v102, align=True, relation="rot_part")
case("v102_rpe_a", "rpe", "euroc", v102_gt, v102, align=True)
case("v102_rpe_1m", "rpe", "euroc", v102_gt, v102, align=True, delta=1.0, delta_unit="m",
     relation="angle_deg")

for est, tag in (("rgbdslam", "rgbdslam"), ("rgbdslam_drift", "drift"),
                 ("rgbdslam_drift_short", "drift_short"), ("ORB_kf_mono", "kf_mono")):
    e = EVO + f"freiburg1_xyz-{est}.txt"
    case(f"fr1_xyz_{tag}", "ape", "tum", xyz_gt, e)
    case(f"fr1_xyz_{tag}_a", "ape", "tum", xyz_gt, e, tag == "rgbdslam", align=True)
    case(f"fr1_xyz_{tag}_as", "ape", "tum", xyz_gt, e, align=True, scale=True)
    case(f"fr1_xyz_{tag}_a_angle_deg", "ape", "tum", xyz_gt, e, align=True, relation="angle_deg")
    case(f"fr1_xyz_{tag}_rpe", "rpe", "tum", xyz_gt, e)
    case(f"fr1_xyz_{tag}_rpe_as_d5", "rpe", "tum", xyz_gt, e, align=True, scale=True, delta=5)
case("fr1_xyz_rgbdslam_tmax002_toffset", "ape", "tum", xyz_gt, EVO + "freiburg1_xyz-rgbdslam.txt",
     align=True, t_max_diff=0.02, t_offset=-0.005)

# RPE on fr2_desk.
case("fr2_desk_orb_rpe", "rpe", "tum", fr2_gt, fr2_orb, True)
case("fr2_desk_orb_rpe_a_d10_all", "rpe", "tum", fr2_gt, fr2_orb, align=True, delta=10,
     all_pairs=True)
case("fr2_desk_orb_rpe_d05m", "rpe", "tum", fr2_gt, fr2_orb, True, delta=0.5, delta_unit="m")
case("fr2_desk_orb_rpe_d05m_all", "rpe", "tum", fr2_gt, fr2_orb, delta=0.5, delta_unit="m",
     all_pairs=True)
case("fr2_desk_orb_rpe_angle_deg", "rpe", "tum", fr2_gt, fr2_orb, relation="angle_deg")
case("fr2_desk_orb_rpe_full_d20", "rpe", "tum", fr2_gt, fr2_orb, delta=20, relation="full")
case("fr2_desk_orb_rpe_rot_part_s", "rpe", "tum", fr2_gt, fr2_orb, scale=True,
     relation="rot_part")
case("fr2_desk_kf_mono_rpe_as", "rpe", "tum", fr2_gt, fr2_kf, align=True, scale=True)
case("fr2_desk_orb_rpe_a_d5deg", "rpe", "tum", fr2_gt, fr2_orb, align=True, delta=5.0,
     delta_unit="d")
case("fr2_desk_orb_rpe_d01rad_angle", "rpe", "tum", fr2_gt, fr2_orb, delta=0.1, delta_unit="r",
     relation="angle_rad")
case("fr1_xyz_rgbdslam_rpe_d10deg_all", "rpe", "tum", xyz_gt, EVO + "freiburg1_xyz-rgbdslam.txt",
     delta=10.0, delta_unit="d", all_pairs=True)
case("fr2_desk_orb_rpe_as_d05m_from_ref", "rpe", "tum", fr2_gt, fr2_orb, align=True, scale=True,
     delta=0.5, delta_unit="m", pairs_from_reference=True)
case("fr2_desk_orb_rpe_d02m_all_tol02", "rpe", "tum", fr2_gt, fr2_orb, delta=0.2, delta_unit="m",
     all_pairs=True, delta_tol=0.2, relation="rot_part")
case("kitti00_sptam_rpe_d20f_from_ref", "rpe", "kitti", kitti_gt, EVO + "KITTI_00_SPTAM.txt",
     delta=20, pairs_from_reference=True, relation="full")
case("kitti00_orb_rpe_d10deg", "rpe", "kitti", kitti_gt, EVO + "KITTI_00_ORB.txt", delta=10.0,
     delta_unit="d", relation="angle_deg")


def flags(options, evo):
    """Command-line flags for evo (underscores) or slamopt (hyphens)."""
    def name(flag):
        return flag.replace("-", "_") if evo else flag
    out = []
    if options.get("align"):
        out.append("-a")
    if options.get("scale"):
        out.append("-s")
    if options.get("origin"):
        out.append("--" + name("align-origin"))
    if "relation" in options:
        out += ["-r", options["relation"]]
    if "n_to_align" in options:
        out += ["--" + name("n-to-align"), str(options["n_to_align"])]
    if "t_max_diff" in options:
        out += ["--" + name("t-max-diff"), repr(options["t_max_diff"])]
    if "t_offset" in options:
        out += ["--" + name("t-offset") + "=" + repr(options["t_offset"])]
    if "delta" in options:
        out += ["--delta", str(options["delta"])]
    if "delta_unit" in options:
        out += ["--" + name("delta-unit"), options["delta_unit"]]
    if "delta_tol" in options:
        out += ["--" + name("delta-tol"), repr(options["delta_tol"])]
    if options.get("all_pairs"):
        out.append("--" + name("all-pairs"))
    if options.get("pairs_from_reference"):
        out.append("--" + name("pairs-from-reference"))
    return out


def run_case(spec, workdir):
    zip_path = Path(workdir) / (spec["name"] + ".zip")
    command = [tool("evo_" + spec["tool"]), spec["format"], str(DATA / spec["ref"]),
               str(DATA / spec["est"])] + flags(spec["options"], evo=True) + [
        "--no_warnings", "--save_results", str(zip_path)]
    env = dict(os.environ, MPLBACKEND="Agg")
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    with zipfile.ZipFile(zip_path) as archive:
        stats = json.loads(archive.read("stats.json"))
        info = json.loads(archive.read("info.json"))
        names = archive.namelist()

        def array(name):
            with archive.open(name) as handle:
                return np.load(handle)
        errors = array("error_array.npy")
        matrix = (array("alignment_transformation_sim3.npy")
                  if "alignment_transformation_sim3.npy" in names else None)
    options = spec["options"]
    scale = None
    if matrix is not None and (options.get("align") or options.get("scale")):
        scale = float(np.cbrt(np.linalg.det(matrix[:3, :3])))
    record = {
        "name": spec["name"],
        "tool": spec["tool"],
        "format": spec["format"],
        "ref": spec["ref"],
        "est": spec["est"],
        "options": options,
        "evo_command": " ".join(["evo_" + spec["tool"], spec["format"], spec["ref"], spec["est"]]
                                + flags(options, evo=True)),
        "slamopt_args": ["eval", spec["tool"], spec["format"], spec["ref"], spec["est"]]
        + flags(options, evo=False),
        "title": info["title"],
        "count": int(errors.size),
        "stats": {k: float(v) for k, v in stats.items()},
        "scale": scale,
        "alignment_matrix": matrix.tolist() if matrix is not None else None,
    }
    if spec["tool"] == "ape" and spec["format"] != "kitti":
        record["matched"] = int(errors.size)
    if spec["keep_errors"]:
        record["errors"] = [float(e) for e in errors]
    return record


def main():
    version = subprocess.run([sys.executable, "-c", "import evo; print(evo.__version__)"],
                             capture_output=True, text=True).stdout.strip()
    records = []
    with tempfile.TemporaryDirectory() as workdir:
        for spec in CASES:
            print("evo:", spec["name"], file=sys.stderr)
            records.append(run_case(spec, workdir))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({
        "generator": "bench/make_evo_reference.py",
        "evo_version": version or "unknown (interpreter differs from evo's)",
        "numpy_version": np.__version__,
        "paths_relative_to": "SLAMOPT_DATA",
        "cases": records,
    }, indent=1) + "\n")
    print(f"wrote {len(records)} cases to {OUT}", file=sys.stderr)


if __name__ == "__main__":
    main()
