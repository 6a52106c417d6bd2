#!/usr/bin/env python3
"""Ceres (through pycolmap's bundle adjuster) vs slamopt on the BAL problems of
$SLAMOPT_DATA/bal (default ../shared/data relative to the repository root).

Ceres side: pycolmap 4.2.1 (Ceres 2.2.0), one thread, Ceres' default tolerances
(function 1e-6, gradient 1e-10, parameter 1e-8, at most 50 iterations), no loss, for
LM + SPARSE_SCHUR, LM + DENSE_SCHUR, DOGLEG (traditional) + SPARSE_SCHUR and DOGLEG (subspace)
+ SPARSE_SCHUR. The BAL problem is converted to COLMAP as in solver-algorithms.md §4:
R_c = F·R_bal, t_c = F·t_bal with F = diag(1, −1, −1), RADIAL camera [f, 0, 0, k1, k2] with
the principal point held fixed, observed v negated. COLMAP's cost zeroes residuals of points
behind the camera, so every final state is converted back to BAL and re-evaluated with the
exact BAL objective ½ Σ r² (numpy, no masking), which is the "exact cost" column.

slamopt side (when `--slamopt BINARY` is given, or target/release/slamopt exists and
`slamopt solve bal` works): `slamopt solve bal FILE --method M --schedule ceres --linear L
--threads 1 --json`, whose final cost is already the exact BAL objective.

Usage:
  python3 bench/bal_vs_ceres.py                 # table, Ceres and slamopt
  python3 bench/bal_vs_ceres.py --write-reference tests/data/ceres_bal_reference.json
  python3 bench/bal_vs_ceres.py --ceres-only --repeat 3
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
FILES = ["problem-21-11315-pre.txt", "problem-39-18060-pre.txt", "problem-49-7776-pre.txt"]
# (method label for the table, Ceres strategy, dogleg type, linear solver, slamopt --method)
CERES_RUNS = [
    ("lm", "LEVENBERG_MARQUARDT", None, "SPARSE_SCHUR", "sparse-schur"),
    ("lm", "LEVENBERG_MARQUARDT", None, "DENSE_SCHUR", "dense-schur"),
    ("dogleg", "DOGLEG", "TRADITIONAL_DOGLEG", "SPARSE_SCHUR", "sparse-schur"),
    ("subspace-dogleg", "DOGLEG", "SUBSPACE_DOGLEG", "SPARSE_SCHUR", "sparse-schur"),
]


def data_dir():
    root = os.environ.get("SLAMOPT_DATA")
    root = Path(root) if root else REPO / ".." / "shared" / "data"
    return root / "bal"


def read_bal(path):
    """Returns (cameras [n,9], points [m,3], cam_idx, pt_idx, observed [k,2])."""
    with open(path) as f:
        header = f.readline().split()
        nc, npt, nobs = (int(v) for v in header)
        obs = np.loadtxt(f, max_rows=nobs, dtype=np.float64)
        values = np.array(f.read().split(), dtype=np.float64)
    cameras = values[: 9 * nc].reshape(nc, 9)
    points = values[9 * nc :].reshape(npt, 3)
    return cameras, points, obs[:, 0].astype(int), obs[:, 1].astype(int), obs[:, 2:4]


def angle_axis_to_matrix(w):
    theta = np.linalg.norm(w)
    if theta < 1e-12:
        k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.eye(3) + k
    a = w / theta
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * (k @ k)


def matrix_to_angle_axis(r):
    cos = np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)
    theta = np.arccos(cos)
    if theta < 1e-12:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # near π: axis from the symmetric part
        m = (r + np.eye(3)) / 2
        axis = np.sqrt(np.maximum(np.diag(m), 0.0))
        i = int(np.argmax(axis))
        axis = m[:, i] / np.sqrt(m[i, i])
        return axis / np.linalg.norm(axis) * theta
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v * theta / (2 * np.sin(theta))


def rotate(cameras, points):
    """R(ω_i)·X_i row-wise (Rodrigues, as Ceres' AngleAxisRotatePoint)."""
    w = cameras[:, :3]
    theta = np.linalg.norm(w, axis=1, keepdims=True)
    safe = np.where(theta > 0, theta, 1.0)
    k = w / safe
    cos, sin = np.cos(theta), np.sin(theta)
    cross = np.cross(k, points)
    dot = np.sum(k * points, axis=1, keepdims=True)
    rodrigues = points * cos + cross * sin + k * dot * (1 - cos)
    small = points + np.cross(w, points)
    return np.where(theta**2 > np.finfo(float).eps, rodrigues, small)


def bal_cost(cameras, points, ci, pi, observed):
    """Exact BAL objective ½ Σ r² (no cheirality masking) and the behind-camera count."""
    c = cameras[ci]
    p_cam = rotate(c, points[pi]) + c[:, 3:6]
    p = -p_cam[:, :2] / p_cam[:, 2:3]
    n = np.sum(p * p, axis=1, keepdims=True)
    radial = 1 + c[:, 7:8] * n + c[:, 8:9] * n * n
    r = c[:, 6:7] * radial * p - observed
    return 0.5 * float(np.sum(r * r)), int(np.sum(p_cam[:, 2] >= 0))


FLIP = np.diag([1.0, -1.0, -1.0])


def to_colmap(pycolmap, cameras, points, ci, pi, observed):
    rec = pycolmap.Reconstruction()
    nc = len(cameras)
    keypoints = [[] for _ in range(nc)]
    track_of_point = [[] for _ in range(len(points))]
    for k in range(len(ci)):
        c = ci[k]
        track_of_point[pi[k]].append((c, len(keypoints[c])))
        keypoints[c].append((observed[k, 0], -observed[k, 1]))
    for c in range(nc):
        f, k1, k2 = cameras[c, 6:9]
        cam = pycolmap.Camera(
            model="RADIAL",
            width=4000,
            height=4000,
            params=[f, 0.0, 0.0, k1, k2],
            camera_id=c + 1,
        )
        rec.add_camera_with_trivial_rig(cam)
        r_c = FLIP @ angle_axis_to_matrix(cameras[c, :3])
        t_c = FLIP @ cameras[c, 3:6]
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(r_c), t_c)
        image = pycolmap.Image(
            name=f"cam{c}",
            keypoints=np.array(keypoints[c], dtype=np.float64).reshape(-1, 2),
            camera_id=c + 1,
            image_id=c + 1,
        )
        rec.add_image_with_trivial_frame(image, pose)
    for p in range(len(points)):
        track = pycolmap.Track()
        for c, idx in track_of_point[p]:
            track.add_element(c + 1, idx)
        rec.add_point3D(points[p], track)
    return rec


def from_colmap(rec, nc, npt):
    cameras = np.zeros((nc, 9))
    for c in range(nc):
        image = rec.image(c + 1)
        pose = image.cam_from_world()
        r_bal = FLIP @ pose.rotation.matrix()
        t_bal = FLIP @ pose.translation
        params = rec.camera(c + 1).params
        cameras[c, :3] = matrix_to_angle_axis(r_bal)
        cameras[c, 3:6] = t_bal
        cameras[c, 6] = params[0]
        cameras[c, 7:9] = params[3:5]
    points = np.zeros((npt, 3))
    # points were added in order, with ids 1..npt
    for p in range(npt):
        points[p] = rec.point3D(p + 1).xyz
    return cameras, points


def ceres_enums(pycolmap):
    """pycolmap's embedded pyceres module (holds the Ceres option enums)."""
    import importlib

    return importlib.import_module("pycolmap._core.pyceres")


def run_ceres(pycolmap, bal, strategy, dogleg_type, linear_solver):
    cameras, points, ci, pi, observed = bal
    rec = to_colmap(pycolmap, cameras, points, ci, pi, observed)
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_principal_point = False
    options.refine_focal_length = True
    options.refine_extra_params = True
    options.print_summary = False
    ceres = options.ceres
    ceres.auto_select_solver_type = False
    so = ceres.solver_options
    so.num_threads = 1
    so.function_tolerance = 1e-6
    so.gradient_tolerance = 1e-10
    so.parameter_tolerance = 1e-8
    so.max_num_iterations = 50
    so.minimizer_progress_to_stdout = False
    so.trust_region_strategy_type = getattr(ceres_enums(pycolmap).TrustRegionStrategyType, strategy)
    if dogleg_type:
        so.dogleg_type = getattr(ceres_enums(pycolmap).DoglegType, dogleg_type)
    so.linear_solver_type = getattr(ceres_enums(pycolmap).LinearSolverType, linear_solver)
    config = pycolmap.BundleAdjustmentConfig()
    for c in range(len(cameras)):
        config.add_image(c + 1)
    adjuster = pycolmap.create_default_bundle_adjuster(options, config, rec)
    start = time.perf_counter()
    summary = adjuster.solve()
    wall = time.perf_counter() - start
    ceres_summary = getattr(summary, "ceres_summary", summary)
    new_cameras, new_points = from_colmap(rec, len(cameras), len(points))
    exact, behind = bal_cost(new_cameras, new_points, ci, pi, observed)
    return {
        "ceres_initial_cost": float(ceres_summary.initial_cost),
        "ceres_final_cost": float(ceres_summary.final_cost),
        "exact_final_cost": exact,
        "behind_camera_final": behind,
        "iterations": int(ceres_summary.num_successful_steps + ceres_summary.num_unsuccessful_steps),
        "successful_steps": int(ceres_summary.num_successful_steps),
        "time_s": wall,
        "ceres_total_time_s": float(ceres_summary.total_time_in_seconds),
        "linear_solver_time_s": float(ceres_summary.linear_solver_time_in_seconds),
        "jacobian_time_s": float(ceres_summary.jacobian_evaluation_time_in_seconds),
        "residual_time_s": float(ceres_summary.residual_evaluation_time_in_seconds),
        "termination": str(ceres_summary.termination_type).split(".")[-1],
    }


def slamopt_binary(explicit):
    candidate = Path(explicit) if explicit else REPO / "target" / "release" / "slamopt"
    if not candidate.is_file():
        return None
    probe = subprocess.run([str(candidate), "solve", "bal", "--help"], capture_output=True)
    return candidate if probe.returncode == 0 else None


def run_slamopt(binary, path, method, linear):
    cmd = [str(binary), "solve", "bal", str(path), "--method", method, "--schedule", "ceres",
           "--linear", linear, "--threads", "1", "--max-iters", "50", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": out.stderr.strip()}
    return json.loads(out.stdout)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write-reference", help="write Ceres' numbers to this JSON file")
    parser.add_argument("--slamopt", help="path to the slamopt binary (default target/release/slamopt)")
    parser.add_argument("--ceres-only", action="store_true")
    parser.add_argument("--slamopt-only", action="store_true", help="read Ceres' numbers from tests/data/ceres_bal_reference.json")
    parser.add_argument("--repeat", type=int, default=1, help="timing runs per configuration (minimum time is reported)")
    parser.add_argument("--files", nargs="*", default=FILES)
    args = parser.parse_args()

    directory = data_dir()
    if not directory.is_dir():
        print(f"skipping: BAL data not found at {directory}")
        return 0

    reference = {}
    if args.slamopt_only:
        with open(REPO / "tests" / "data" / "ceres_bal_reference.json") as f:
            reference = json.load(f)
    else:
        import pycolmap

        reference = {
            "tool": f"pycolmap {pycolmap.__version__} (Ceres bundled), 1 thread",
            "options": "function_tolerance 1e-6, gradient_tolerance 1e-10, parameter_tolerance 1e-8, "
            "max_num_iterations 50, no loss, principal point fixed, BAL->COLMAP per solver-algorithms.md §4",
            "exact_cost": "final state converted back to BAL and evaluated with ½Σr² (no cheirality masking)",
            "time_s": f"wall time of BundleAdjuster.solve(), minimum over {args.repeat} runs",
            "problems": {},
        }
        for name in args.files:
            bal = read_bal(directory / name)
            initial, behind = bal_cost(*bal)
            entry = {"initial_cost": initial, "behind_camera_initial": behind, "runs": []}
            for label, strategy, dogleg_type, linear, _ in CERES_RUNS:
                best = None
                for _ in range(args.repeat):
                    result = run_ceres(pycolmap, bal, strategy, dogleg_type, linear)
                    if best is None or result["time_s"] < best["time_s"]:
                        best = result
                best.update({"method": label, "linear_solver": linear})
                entry["runs"].append(best)
                print(f"ceres {name} {label} {linear}: exact {best['exact_final_cost']:.6f} "
                      f"({best['iterations']} it, {best['time_s']:.3f} s)", file=sys.stderr)
            reference["problems"][name] = entry
        if args.write_reference:
            with open(args.write_reference, "w") as f:
                json.dump(reference, f, indent=2)
                f.write("\n")

    binary = None if args.ceres_only else slamopt_binary(args.slamopt)
    if binary is None and not args.ceres_only:
        print("note: `slamopt solve bal` not available; Ceres side only", file=sys.stderr)

    header = f"{'file':<26} {'method':<16} {'linear':<13} {'ceres exact cost':>17} {'it':>3} {'ceres s':>8}"
    if binary:
        header += f" {'slamopt cost':>15} {'it':>3} {'slamopt s':>9} {'ratio':>6}"
    print(header)
    for name in args.files:
        if name not in reference["problems"]:
            continue
        for run in reference["problems"][name]["runs"]:
            line = (f"{name:<26} {run['method']:<16} {run['linear_solver'].lower().replace('_', '-'):<13} "
                    f"{run['exact_final_cost']:>17.6f} {run['iterations']:>3} {run['time_s']:>8.3f}")
            if binary:
                linear = run["linear_solver"].lower().replace("_", "-")
                best = None
                for _ in range(args.repeat):
                    s = run_slamopt(binary, directory / name, run["method"], linear)
                    if "error" in s:
                        best = s
                        break
                    if best is None or s["time_s"] < best["time_s"]:
                        best = s
                if "error" in best:
                    line += f"  error: {best['error'][:60]}"
                else:
                    line += (f" {best['final_cost']:>15.6f} {best['iterations']:>3} {best['time_s']:>9.3f}"
                             f" {best['time_s'] / run['time_s']:>6.2f}")
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
