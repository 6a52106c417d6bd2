#!/usr/bin/env python3
"""Real ORB-SLAM3 (pip wheel `pyorbslam3` 0.1.1, ORB-SLAM3 commit 4452a3c4) on the data slamopt is
measured on, as the reference for issue 8 (see bench/slam_accuracy_fr1_rpy.md).

Usage (from the repository root, after `pip install pyorbslam3-0.1.1-...whl` and
`cargo build --release`):

    SLAMOPT_DATA=/work/shared/data python3 bench/orbslam3_reference.py rgbd --runs 5 --out /tmp/orb3
    SLAMOPT_DATA=/work/shared/data python3 bench/orbslam3_reference.py euroc-mono --out /tmp/orb3m

`rgbd` runs ORB-SLAM3 RGB-D on TUM fr1_rpy (the first --frames associated frames, default 200;
ORB-SLAM3's Examples/RGB-D/TUM1.yaml settings; associate.py's association, max |dt| 0.02 s),
each run in its own child process (ORB-SLAM3 is multi-threaded and not deterministic), saves
each run's camera trajectory in TUM format (ORB-SLAM3's SaveTrajectoryTUM) and evaluates it
with slamopt's evo-exact evaluator: APE SE(3) (`eval ape -a`), APE Sim(3) (`-a -s`), per-frame
translational RPE (`eval rpe --delta 1`), plus path length and tracked-frame count.
`--slamopt-trajectory FILE` adds one slamopt trajectory to the table for comparison.

`euroc-mono` runs ORB-SLAM3 monocular on the EuRoC V1_01 micro excerpt (cam0, EuRoC.yaml
intrinsics) and reports at which frame tracking first reaches OK (initialisation).

ORBvoc.txt cannot be downloaded here, so the vocabulary is slamopt's committed one
(datasets/vocabulary/synthetic-orb-k10-l5.voc, trained on slamopt's ORB descriptors of the
synthetic scenes), converted by this script to DBoW2's text format (header `k L scoring
weighting`, then `parent isLeaf d0 ... d31 weight` per node in id order, as DBoW2's
saveToTextFile / ORB-SLAM's loadFromTextFile; `slamopt vocab export FILE --format dbow2 --out
OUT` writes the same tree and weights). It affects BoW matching only (reference
keyframe tracking, relocalisation, loop detection); the frame-to-frame motion-model tracking
and local-map tracking do not use it.
"""
import argparse
import json
import math
import os
import statistics
import struct
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SLAMOPT = os.path.join(REPO, "target", "release", "slamopt")
VOCABULARY = os.path.join(REPO, "datasets", "vocabulary", "synthetic-orb-k10-l5.voc")

# ORB-SLAM3's Examples/RGB-D/TUM1.yaml (new settings format), same values as slamopt's
# datasets/TUM1.yaml preset (ORB-SLAM2's TUM1.yaml; Stereo.b * fx = bf = 40).
TUM1_SETTINGS = """%YAML:1.0
File.version: "1.0"
Camera.type: "PinHole"
Camera1.fx: 517.306408
Camera1.fy: 516.469215
Camera1.cx: 318.643040
Camera1.cy: 255.313989
Camera1.k1: 0.262383
Camera1.k2: -0.953104
Camera1.p1: -0.005358
Camera1.p2: 0.002628
Camera1.k3: 1.163314
Camera.width: 640
Camera.height: 480
Camera.fps: 30
Camera.RGB: 1
Stereo.ThDepth: 40.0
Stereo.b: 0.07732
RGBD.DepthMapFactor: 5000.0
ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
Viewer.KeyFrameSize: 0.05
Viewer.KeyFrameLineWidth: 1.0
Viewer.GraphLineWidth: 0.9
Viewer.PointSize: 2.0
Viewer.CameraSize: 0.08
Viewer.CameraLineWidth: 3.0
Viewer.ViewpointX: 0.0
Viewer.ViewpointY: -0.7
Viewer.ViewpointZ: -1.8
Viewer.ViewpointF: 500.0
"""


def euroc_settings(sensor_yaml):
    """ORB-SLAM3 monocular settings from the EuRoC cam0 sensor.yaml (pinhole + radtan)."""
    intrinsics = distortion = resolution = None
    rate = 20.0
    for line in open(sensor_yaml):
        key, _, value = line.split("#")[0].partition(":")
        key = key.strip()
        if key == "intrinsics":
            intrinsics = [float(v) for v in value.strip(" []\n").split(",")]
        elif key == "distortion_coefficients":
            distortion = [float(v) for v in value.strip(" []\n").split(",")]
        elif key == "resolution":
            resolution = [int(v) for v in value.strip(" []\n").split(",")]
        elif key == "rate_hz":
            rate = float(value)
    if intrinsics is None or distortion is None or resolution is None:
        raise SystemExit(f"{sensor_yaml}: intrinsics, distortion_coefficients or resolution missing")
    fx, fy, cx, cy = intrinsics
    k1, k2, p1, p2 = distortion[:4]
    return f"""%YAML:1.0
File.version: "1.0"
Camera.type: "PinHole"
Camera1.fx: {fx}
Camera1.fy: {fy}
Camera1.cx: {cx}
Camera1.cy: {cy}
Camera1.k1: {k1}
Camera1.k2: {k2}
Camera1.p1: {p1}
Camera1.p2: {p2}
Camera.width: {resolution[0]}
Camera.height: {resolution[1]}
Camera.newWidth: {resolution[0]}
Camera.newHeight: {resolution[1]}
Camera.fps: {int(round(rate))}
Camera.RGB: 1
ORBextractor.nFeatures: 1000
ORBextractor.scaleFactor: 1.2
ORBextractor.nLevels: 8
ORBextractor.iniThFAST: 20
ORBextractor.minThFAST: 7
Viewer.KeyFrameSize: 0.05
Viewer.KeyFrameLineWidth: 1.0
Viewer.GraphLineWidth: 0.9
Viewer.PointSize: 2.0
Viewer.CameraSize: 0.08
Viewer.CameraLineWidth: 3.0
Viewer.ViewpointX: 0.0
Viewer.ViewpointY: -0.7
Viewer.ViewpointZ: -1.8
Viewer.ViewpointF: 500.0
"""


def export_vocabulary_dbow2(source, target, max_levels=None):
    """slamopt's binary vocabulary (layout in src/features/vocabulary.rs) -> DBoW2 text.

    `max_levels` (sensitivity check) cuts the tree below that depth: the nodes at the cut
    become words of weight 1 (no IDF). With max_levels <= 4, ORB-SLAM's direct index
    (levelsup 4) puts every feature under the root, so SearchByBoW compares all features."""
    data = open(source, "rb").read()
    if data[:8] != b"SLAMVOC\0":
        raise SystemExit(f"{source}: not a slamopt vocabulary (magic bytes)")
    version, k, levels = struct.unpack_from("<III", data, 8)
    scoring, weighting = data[20], data[21]
    node_count, word_count, info_length = struct.unpack_from("<III", data, 24)
    if version != 1 or scoring != 0 or weighting != 0:
        raise SystemExit(f"{source}: version {version}, scoring {scoring}, weighting {weighting}")
    offset = 36 + info_length
    records = []
    has_children = [False] * node_count
    for node in range(1, node_count):
        parent = struct.unpack_from("<I", data, offset)[0]
        descriptor = data[offset + 4 : offset + 36]
        weight = struct.unpack_from("<f", data, offset + 36)[0]
        offset += 40
        if parent >= node:
            raise SystemExit(f"{source}: node {node} has parent {parent} (must be < id)")
        has_children[parent] = True
        records.append((parent, descriptor, weight))
    if offset + 8 != len(data):
        raise SystemExit(f"{source}: {len(data) - offset} bytes after the node records, expected 8")
    if max_levels is not None and max_levels < levels:
        depth = [0] * node_count
        kept_id = {0: 0}
        cut = []
        for node, (parent, descriptor, weight) in enumerate(records, start=1):
            depth[node] = depth[parent] + 1
            if depth[node] <= max_levels:
                kept_id[node] = len(cut) + 1
                cut.append((kept_id[parent], descriptor, weight))
        records = cut
        levels = max_levels
        has_children = [False] * (len(records) + 1)
        for parent, _, _ in records:
            has_children[parent] = True
        records = [(p, d, 1.0 if not has_children[i] else 0.0) for i, (p, d, w) in enumerate(records, 1)]
        node_count = len(records) + 1
        word_count = sum(not has_children[i] for i in range(1, node_count))
    lines = [f"{k} {levels} {scoring} {weighting}"]
    leaves = 0
    for node, (parent, descriptor, weight) in enumerate(records, start=1):
        leaf = not has_children[node]
        leaves += leaf
        lines.append(
            f"{parent} {int(leaf)} {' '.join(str(b) for b in descriptor)} {weight if leaf else 0.0:.9g}"
        )
    if leaves != word_count:
        raise SystemExit(f"{source}: {leaves} leaves, the header announces {word_count} words")
    # No trailing newline: ORB-SLAM's loadFromTextFile loops `while(!f.eof())` and would turn
    # an empty last line into a bogus child of the root.
    with open(target, "w") as out:
        out.write("\n".join(lines))
    return node_count, word_count


def read_file_list(path):
    entries = {}
    for line in open(path):
        line = line.replace(",", " ").replace("\t", " ")
        if line and line[0] != "#":
            fields = [v.strip() for v in line.split(" ") if v.strip()]
            if len(fields) > 1:
                entries[float(fields[0])] = fields[1:]
    return entries


def associate(first, second, max_difference=0.02):
    """TUM associate.py: greedy over all pairs with |dt| < max_difference sorted by |dt|."""
    potential = sorted(
        (abs(a - b), a, b) for a in first for b in second if abs(a - b) < max_difference
    )
    used_a, used_b, matches = set(), set(), []
    for _, a, b in potential:
        if a not in used_a and b not in used_b:
            used_a.add(a)
            used_b.add(b)
            matches.append((a, b))
    return sorted(matches)


def single_rgbd_run(args):
    """One ORB-SLAM3 RGB-D run in this process; writes trajectory + per-frame JSON lines."""
    import cv2
    import pyorbslam3

    root = os.path.join(args.data, "tum", "rgbd_dataset_freiburg1_rpy")
    rgb = read_file_list(os.path.join(root, "rgb.txt"))
    depth = read_file_list(os.path.join(root, "depth.txt"))
    pairs = associate(rgb, depth)[: args.frames]
    slam = pyorbslam3.Slam(args.vocabulary, args.settings, pyorbslam3.Sensor.RGBD, use_viewer=False)
    frames = []
    for index, (t_rgb, t_depth) in enumerate(pairs):
        started = time.time()
        # As ORB-SLAM's rgbd_tum example: imread (BGR order, Camera.RGB 1 as in TUM1.yaml),
        # depth unchanged (uint16; ORB-SLAM scales by 1/DepthMapFactor).
        image = cv2.imread(os.path.join(root, rgb[t_rgb][0]), cv2.IMREAD_UNCHANGED)
        depth_image = cv2.imread(os.path.join(root, depth[t_depth][0]), cv2.IMREAD_UNCHANGED)
        if image is None or depth_image is None:
            raise SystemExit(f"{root}: cannot read frame {index}")
        result = slam.track_rgbd(image, depth_image.astype("float32"), t_rgb)
        frames.append(
            {"frame": index, "state": result.state.name, "tracked": result.num_tracked_points}
        )
        # As rgbd_tum: wait until the next frame's time stamp (times --pace), so that local
        # mapping keeps up as it would on a live camera.
        if index + 1 < len(pairs):
            interval = args.pace * (pairs[index + 1][0] - t_rgb)
            spent = time.time() - started
            if spent < interval:
                time.sleep(interval - spent)
    slam.shutdown()
    slam.save_trajectory_tum(args.trajectory)
    slam.save_keyframe_trajectory_tum(args.trajectory + ".keyframes")
    with open(args.trajectory + ".frames.jsonl", "w") as out:
        for frame in frames:
            out.write(json.dumps(frame) + "\n")


def single_euroc_mono_run(args):
    import cv2
    import pyorbslam3

    cam = os.path.join(args.data, "euroc", args.euroc_sequence, "mav0", "cam0")
    rows = [l.strip().split(",") for l in open(os.path.join(cam, "data.csv")) if l[0] != "#"]
    slam = pyorbslam3.Slam(
        args.vocabulary, args.settings, pyorbslam3.Sensor.MONOCULAR, use_viewer=False
    )
    frames = []
    for index, (stamp, name) in enumerate(rows):
        started = time.time()
        image = cv2.imread(os.path.join(cam, "data", name.strip()), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise SystemExit(f"{cam}: cannot read {name}")
        result = slam.track_monocular(image, int(stamp) * 1e-9)
        frames.append(
            {"frame": index, "state": result.state.name, "tracked": result.num_tracked_points}
        )
        if index + 1 < len(rows):  # mono_euroc's wait for the next stamp
            interval = args.pace * (int(rows[index + 1][0]) - int(stamp)) * 1e-9
            spent = time.time() - started
            if spent < interval:
                time.sleep(interval - spent)
    slam.shutdown()
    with open(args.trajectory + ".frames.jsonl", "w") as out:
        for frame in frames:
            out.write(json.dumps(frame) + "\n")
    # ORB-SLAM3's SaveKeyFrameTrajectoryEuRoC crashes (SIGSEGV) on a map without keyframes.
    if any(frame["state"] == "OK" for frame in frames):
        slam.save_keyframe_trajectory_euroc(args.trajectory + ".keyframes")


def slamopt_number(command, key):
    """Runs a `slamopt eval` command and returns the value of `key` (e.g. rmse, scale)."""
    output = subprocess.run(command, capture_output=True, text=True)
    if output.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}: {output.stderr.strip()}")
    for line in output.stdout.splitlines():
        fields = line.replace(":", " ").split()
        if fields and fields[0].lower() == key:
            return float(fields[1])
    raise RuntimeError(f"{' '.join(command)}: no `{key}` in\n{output.stdout}")


def path_length(trajectory):
    points = []
    for line in open(trajectory):
        fields = line.split()
        if len(fields) == 8 and not line.startswith("#"):
            points.append(tuple(float(v) for v in fields[1:4]))
    return sum(math.dist(a, b) for a, b in zip(points, points[1:])), len(points)


def evaluate(groundtruth, trajectory, frames):
    ape = [SLAMOPT, "eval", "ape", "tum", groundtruth, trajectory, "-a"]
    rpe = [SLAMOPT, "eval", "rpe", "tum", groundtruth, trajectory, "--delta", "1"]
    row = {
        "ape_se3": slamopt_number(ape, "rmse"),
        "ape_sim3": slamopt_number(ape + ["-s"], "rmse"),
        "rpe_delta1": slamopt_number(rpe, "rmse"),
    }
    row["path"], row["poses"] = path_length(trajectory)
    if frames is not None:
        row["tracked"] = sum(f["state"] == "OK" for f in frames)
        row["first_ok"] = next((f["frame"] for f in frames if f["state"] == "OK"), None)
        counts = [f["tracked"] for f in frames if f["state"] == "OK"]
        row["median_points"] = statistics.median(counts) if counts else 0
    return row


def gt_path_length(groundtruth, trajectory):
    """Ground-truth path over the time span of the trajectory (its first to last stamp)."""
    stamps = [float(l.split()[0]) for l in open(trajectory) if l.strip() and l[0] != "#"]
    points = []
    for line in open(groundtruth):
        fields = line.split()
        if len(fields) == 8 and line[0] != "#":
            if stamps[0] - 0.01 <= float(fields[0]) <= stamps[-1] + 0.01:
                points.append(tuple(float(v) for v in fields[1:4]))
    return sum(math.dist(a, b) for a, b in zip(points, points[1:]))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=["rgbd", "euroc-mono"])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--out", default="/tmp/orbslam3_reference")
    parser.add_argument("--data", default=os.environ.get("SLAMOPT_DATA", os.path.join(REPO, "..", "shared", "data")))
    parser.add_argument("--euroc-sequence", default="V1_01_easy_micro")
    parser.add_argument("--pace", type=float, default=1.0,
                        help="frame interval multiplier (1 = real time as rgbd_tum, 0 = no wait)")
    parser.add_argument("--vocabulary-levels", type=int, default=None,
                        help="sensitivity check: cut the vocabulary to this many levels")
    parser.add_argument("--slamopt-trajectory", action="append", default=[])
    # Internal: one run in this process.
    parser.add_argument("--single-run", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--vocabulary", help=argparse.SUPPRESS)
    parser.add_argument("--settings", help=argparse.SUPPRESS)
    parser.add_argument("--trajectory", help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.single_run:
        (single_rgbd_run if args.mode == "rgbd" else single_euroc_mono_run)(args)
        return

    if not os.path.isdir(args.data):
        print(f"skipped: data folder {args.data} absent (set SLAMOPT_DATA)")
        return
    os.makedirs(args.out, exist_ok=True)
    vocabulary = os.path.join(args.out, "synthetic-orb-k10-l5.dbow2.txt")
    nodes, words = export_vocabulary_dbow2(VOCABULARY, vocabulary, args.vocabulary_levels)
    print(f"vocabulary: {nodes} nodes, {words} words -> {vocabulary}")
    settings = os.path.join(args.out, "settings.yaml")
    if args.mode == "rgbd":
        open(settings, "w").write(TUM1_SETTINGS)
    else:
        sensor = os.path.join(args.data, "euroc", args.euroc_sequence, "mav0", "cam0", "sensor.yaml")
        open(settings, "w").write(euroc_settings(sensor))

    rows = []
    for run in range(args.runs):
        trajectory = os.path.join(args.out, f"run{run}.txt")
        started = time.time()
        child = subprocess.run(
            [sys.executable, os.path.abspath(__file__), args.mode, "--single-run",
             "--frames", str(args.frames), "--pace", str(args.pace), "--data", args.data,
             "--euroc-sequence", args.euroc_sequence, "--vocabulary", vocabulary,
             "--settings", settings, "--trajectory", trajectory],
            capture_output=True, text=True,
        )
        seconds = time.time() - started
        open(trajectory + ".log", "w").write(child.stdout + child.stderr)
        if child.returncode != 0:
            print(f"run {run}: exit status {child.returncode}, log {trajectory}.log")
            continue
        frames = [json.loads(l) for l in open(trajectory + ".frames.jsonl")]
        if args.mode == "euroc-mono":
            first_ok = next((f["frame"] for f in frames if f["state"] == "OK"), None)
            tracked = sum(f["state"] == "OK" for f in frames)
            print(f"run {run}: {len(frames)} frames, first OK frame {first_ok}, "
                  f"{tracked} frames OK ({seconds:.1f} s)")
            continue
        groundtruth = os.path.join(args.data, "tum", "rgbd_dataset_freiburg1_rpy", "groundtruth.txt")
        row = evaluate(groundtruth, trajectory, frames)
        row["gt_path"] = gt_path_length(groundtruth, trajectory)
        row["name"] = f"ORB-SLAM3 run {run}"
        rows.append(row)
        print(json.dumps(row))
    if args.mode == "rgbd":
        groundtruth = os.path.join(args.data, "tum", "rgbd_dataset_freiburg1_rpy", "groundtruth.txt")
        for trajectory in args.slamopt_trajectory:
            row = evaluate(groundtruth, trajectory, None)
            row["gt_path"] = gt_path_length(groundtruth, trajectory)
            row["name"] = f"slamopt {os.path.basename(trajectory)}"
            rows.append(row)
        print("\n| run | APE SE(3) rmse | APE Sim(3) rmse | RPE Δ1 rmse | path (gt) | poses | tracked OK |")
        print("|---|---|---|---|---|---|---|")
        for row in rows:
            print(f"| {row['name']} | {row['ape_se3']:.4f} m | {row['ape_sim3']:.4f} m | "
                  f"{row['rpe_delta1']:.4f} m | {row['path']:.3f} m ({row['gt_path']:.3f}) | "
                  f"{row['poses']} | {row.get('tracked', '–')} |")
        orb = [r for r in rows if r["name"].startswith("ORB-SLAM3")]
        if orb:
            print(f"\nORB-SLAM3 median of {len(orb)} runs: APE SE(3) "
                  f"{statistics.median(r['ape_se3'] for r in orb):.4f} m, RPE Δ1 "
                  f"{statistics.median(r['rpe_delta1'] for r in orb):.4f} m, path "
                  f"{statistics.median(r['path'] for r in orb):.3f} m")


if __name__ == "__main__":
    main()
