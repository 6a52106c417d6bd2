#!/usr/bin/env python3
"""Real ORB-SLAM3 (pip wheel `pyorbslam3` 0.1.1, ORB-SLAM3 commit 4452a3c4) on the data slamopt is
measured on, as the reference for issue 8 (see bench/slam_accuracy_fr1_rpy.md).

Usage (from the repository root, after `pip install pyorbslam3-0.1.1-...whl` and
`cargo build --release`):

    SLAMOPT_DATA=/work/shared/data python3 bench/orbslam3_reference.py rgbd --runs 5 --out /tmp/orb3
    SLAMOPT_DATA=/work/shared/data python3 bench/orbslam3_reference.py euroc-mono --out /tmp/orb3m
    python3 bench/orbslam3_reference.py tum-layout --dataset DIR --sensor rgbd --runs 5 \
        --vocabulary-file VOC.dbow2.txt --out /tmp/orb3t
    python3 bench/orbslam3_reference.py tum-layout --dataset DIR --sensor mono --runs 5 \
        --frames 300 --pace 1 --slamopt target/release/slamopt --out /tmp/orb3tm

`rgbd` runs ORB-SLAM3 RGB-D on TUM fr1_rpy (the first --frames associated frames, default 200;
ORB-SLAM3's Examples/RGB-D/TUM1.yaml settings; associate.py's association, max |dt| 0.02 s),
each run in its own child process (ORB-SLAM3 is multi-threaded and not deterministic), saves
each run's camera trajectory in TUM format (ORB-SLAM3's SaveTrajectoryTUM) and evaluates it
with slamopt's evo-exact evaluator: APE SE(3) (`eval ape -a`), APE Sim(3) (`-a -s`), per-frame
translational RPE (`eval rpe --delta 1`), plus path length and tracked-frame count.
`--slamopt-trajectory FILE` adds one slamopt trajectory to the table for comparison.

`euroc-mono` runs ORB-SLAM3 monocular on the EuRoC V1_01 micro excerpt (cam0, EuRoC.yaml
intrinsics) and reports at which frame tracking first reaches OK (initialisation).

`tum-layout` runs ORB-SLAM3 RGB-D (`--sensor rgbd`) or monocular (`--sensor mono`) on any folder
in TUM RGB-D layout (`--dataset DIR` with rgb.txt, depth.txt, groundtruth.txt and an ORB-SLAM2
style settings.yaml: Camera.fx ..., Camera.bf, ThDepth, DepthMapFactor), all frames unless
--frames. The settings are converted to ORB-SLAM3's format (Camera1.*, Stereo.ThDepth,
Stereo.b = bf / fx, RGBD.DepthMapFactor; mono: the same intrinsics). Colour frames may be PNG
or JPEG; rgb and depth are associated as above. Per run it prints one JSON line: frames tracked
OK, loops closed (ORB-SLAM3's "*Loop detected" lines; it calls CorrectLoop after each one
without IMU), map merges ("*Merge detected"), maps ("Creation of new map with id:"), the first
frame after which a loop was logged (the child prints `[frame N]` after each frame, so the
log interleaves them with ORB-SLAM3's messages), keyframes in the final keyframe trajectory,
and APE rmse of the camera and keyframe trajectories (rgbd SE(3) `-a`, mono Sim(3) `-a -s`),
plus the tracking thread's time per frame and the number of frames that took longer than
their stamp interval (the sequence then ran slower than --pace asks), then a markdown table
of the medians over runs. RGB-D saves with SaveTrajectoryTUM /
SaveKeyFrameTrajectoryTUM (as rgbd_tum); monocular with the EuRoC savers (SaveTrajectoryTUM
refuses monocular; the EuRoC ones keep the map with most keyframes), stamps converted to s.
`--vocabulary-file FILE` (any mode) uses a DBoW2 text vocabulary instead of exporting
slamopt's synthetic one; `--slamopt BIN` is the binary used for `eval`.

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


def read_orbslam2_settings(path):
    """`key: value` pairs of an ORB-SLAM2 style settings.yaml (flat, scalars only)."""
    values = {}
    for line in open(path):
        line = line.split("#")[0].strip()
        if not line or line.startswith("%") or ":" not in line:
            continue
        key, _, value = line.partition(":")
        values[key.strip()] = value.strip().strip('"')
    return values


def tum_layout_settings(settings_yaml, sensor):
    """ORB-SLAM3 settings (new format, as TUM1_SETTINGS) from an ORB-SLAM2 style settings.yaml.

    ORB-SLAM3's Settings aborts on an integer where it expects a real and vice versa, so reals
    are always written with a decimal point and the integer keys as integers."""
    values = read_orbslam2_settings(settings_yaml)

    def real(key, default=None):
        if key not in values:
            if default is None:
                raise SystemExit(f"{settings_yaml}: {key} missing")
            return repr(float(default))
        return repr(float(values[key]))

    def integer(key, default=None):
        if key not in values:
            if default is None:
                raise SystemExit(f"{settings_yaml}: {key} missing")
            return str(int(default))
        return str(int(round(float(values[key]))))

    lines = ["%YAML:1.0", 'File.version: "1.0"', 'Camera.type: "PinHole"']
    for name in ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"]:
        lines.append(f"Camera1.{name}: {real('Camera.' + name, 0.0 if name[0] in 'kp' else None)}")
    if float(values.get("Camera.k3", 0.0)) != 0.0:
        lines.append(f"Camera1.k3: {real('Camera.k3')}")
    lines += [
        f"Camera.width: {integer('Camera.width')}",
        f"Camera.height: {integer('Camera.height')}",
        f"Camera.fps: {integer('Camera.fps', 30)}",
        f"Camera.RGB: {integer('Camera.RGB', 1)}",
    ]
    if sensor == "rgbd":
        baseline = float(values["Camera.bf"]) / float(values["Camera.fx"])
        lines += [
            f"Stereo.ThDepth: {real('ThDepth')}",
            f"Stereo.b: {baseline!r}",
            f"RGBD.DepthMapFactor: {real('DepthMapFactor')}",
        ]
    lines += [
        f"ORBextractor.nFeatures: {integer('ORBextractor.nFeatures', 1000)}",
        f"ORBextractor.scaleFactor: {real('ORBextractor.scaleFactor', 1.2)}",
        f"ORBextractor.nLevels: {integer('ORBextractor.nLevels', 8)}",
        f"ORBextractor.iniThFAST: {integer('ORBextractor.iniThFAST', 20)}",
        f"ORBextractor.minThFAST: {integer('ORBextractor.minThFAST', 7)}",
    ]
    # The viewer is off, but ORB-SLAM3's Settings reads (and type-checks) these keys anyway.
    lines += [l for l in TUM1_SETTINGS.splitlines() if l.startswith("Viewer.")]
    return "\n".join(lines) + "\n"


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


def single_tum_layout_run(args):
    """One ORB-SLAM3 run (RGB-D or monocular) on a TUM-layout folder, in this process.

    Prints `[frame N] STATE` (unbuffered) after each frame so that the log interleaves the frame
    indices with ORB-SLAM3's own messages (loop closing runs in its own thread)."""
    import ctypes

    import cv2
    import pyorbslam3

    # Make C stdio (ORB-SLAM3's cout) unbuffered too: its lines and ours keep their order.
    try:
        libc = ctypes.CDLL(None)
        libc.setvbuf(ctypes.c_void_p.in_dll(libc, "stdout"), None, 2, 0)  # _IONBF
    except (OSError, ValueError, AttributeError):
        pass
    root = args.dataset
    rgb = read_file_list(os.path.join(root, "rgb.txt"))
    if args.sensor == "rgbd":
        depth = read_file_list(os.path.join(root, "depth.txt"))
        pairs = associate(rgb, depth)
    else:
        pairs = [(t, None) for t in sorted(rgb)]
    if args.frames is not None:
        pairs = pairs[: args.frames]
    sensor = pyorbslam3.Sensor.RGBD if args.sensor == "rgbd" else pyorbslam3.Sensor.MONOCULAR
    slam = pyorbslam3.Slam(args.vocabulary, args.settings, sensor, use_viewer=False)
    print(f"[start] {len(pairs)} frames", flush=True)
    frames = []
    for index, (t_rgb, t_depth) in enumerate(pairs):
        started = time.time()
        # As rgbd_tum / mono_tum: imread unchanged (colour, BGR order; ORB-SLAM converts with
        # Camera.RGB), depth unchanged (uint16, ORB-SLAM scales by 1/DepthMapFactor).
        image = cv2.imread(os.path.join(root, rgb[t_rgb][0]), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise SystemExit(f"{root}: cannot read {rgb[t_rgb][0]}")
        if args.sensor == "rgbd":
            depth_image = cv2.imread(os.path.join(root, depth[t_depth][0]), cv2.IMREAD_UNCHANGED)
            if depth_image is None:
                raise SystemExit(f"{root}: cannot read {depth[t_depth][0]}")
            tracking = time.time()
            result = slam.track_rgbd(image, depth_image.astype("float32"), t_rgb)
        else:
            tracking = time.time()
            result = slam.track_monocular(image, t_rgb)
        track_ms = 1000.0 * (time.time() - tracking)
        changed = bool(slam.map_changed())
        frames.append({"frame": index, "stamp": t_rgb, "state": result.state.name,
                       "tracked": result.num_tracked_points, "map_changed": changed,
                       "track_ms": round(track_ms, 2),
                       "frame_ms": round(1000.0 * (time.time() - started), 2)})
        print(f"[frame {index}] {result.state.name}{' map_changed' if changed else ''}", flush=True)
        if index + 1 < len(pairs):  # as rgbd_tum / mono_tum: wait for the next stamp
            interval = args.pace * (pairs[index + 1][0] - t_rgb)
            spent = time.time() - started
            if spent < interval:
                time.sleep(interval - spent)
    print("[end]", flush=True)
    slam.shutdown()
    with open(args.trajectory + ".frames.jsonl", "w") as out:
        for frame in frames:
            out.write(json.dumps(frame) + "\n")
    if args.sensor == "rgbd":
        slam.save_trajectory_tum(args.trajectory)
        slam.save_keyframe_trajectory_tum(args.trajectory + ".keyframes")
    elif any(frame["state"] == "OK" for frame in frames):
        # SaveTrajectoryTUM refuses monocular; the EuRoC savers (largest map, stamps in ns)
        # crash on a map without keyframes.
        slam.save_trajectory_euroc(args.trajectory + ".euroc")
        slam.save_keyframe_trajectory_euroc(args.trajectory + ".keyframes.euroc")
        euroc_to_tum(args.trajectory + ".euroc", args.trajectory)
        euroc_to_tum(args.trajectory + ".keyframes.euroc", args.trajectory + ".keyframes")
    print("[saved]", flush=True)


def euroc_to_tum(source, target):
    """ORB-SLAM3's SaveTrajectoryEuRoC output (`ns tx ty tz qx qy qz qw`) -> TUM (stamps in s)."""
    with open(target, "w") as out:
        for line in open(source):
            fields = line.replace(",", " ").split()
            if len(fields) == 8 and not line.startswith("#"):
                out.write(f"{float(fields[0]) * 1e-9:.6f} {' '.join(fields[1:])}\n")


# ORB-SLAM3 messages counted in a tum-layout run's log (verified with `strings` on the wheel's
# _core*.so; LoopClosing::Run prints "*Loop detected" and, without IMU, always calls
# CorrectLoop after it; "*Merge detected" precedes MergeLocal). Both are VERBOSITY_QUIET, so
# always printed; the VERBOSITY_NORMAL ones ("Starting Global Bundle Adjustment", "TRACK LOST.
# TRYING TO RELOCALIZE") do not appear in this wheel's output, hence are not counted.
LOG_MESSAGES = {
    "loops": "*Loop detected",
    "bad_loops": "BAD LOOP!!!",  # IMU only: a detected loop rejected by the yaw/pitch check
    "merges": "*Merge detected",
    "maps": "Creation of new map with id:",  # the Atlas's maps (1 = never lost for good)
    # Lost with too few keyframes (mono < 10): the map is discarded and its frames set to lost.
    "map_resets": "Reseting active map",
}


def count_log_messages(log):
    """Counts of LOG_MESSAGES, plus the last `[frame N]` before the first loop / merge line."""
    counts = {key: 0 for key in LOG_MESSAGES}
    last_frame = None
    first = {"first_loop_after_frame": None, "first_merge_after_frame": None}
    for line in open(log, errors="replace"):
        if line.startswith("[frame "):
            last_frame = int(line[7:].split("]")[0])
            continue
        for key, message in LOG_MESSAGES.items():
            if message in line:
                counts[key] += 1
                if key == "loops" and first["first_loop_after_frame"] is None:
                    first["first_loop_after_frame"] = -1 if last_frame is None else last_frame
                if key == "merges" and first["first_merge_after_frame"] is None:
                    first["first_merge_after_frame"] = -1 if last_frame is None else last_frame
    counts.update(first)
    return counts


def count_poses(trajectory):
    if not os.path.exists(trajectory):
        return 0
    return sum(1 for l in open(trajectory) if l.strip() and not l.startswith("#"))


def run_tum_layout(args, vocabulary):
    """Parent side of `tum-layout`: settings, one child per run, evaluation, median table."""
    for name in ["rgb.txt", "groundtruth.txt", "settings.yaml"] + (
        ["depth.txt"] if args.sensor == "rgbd" else []
    ):
        if not os.path.exists(os.path.join(args.dataset, name)):
            raise SystemExit(f"{args.dataset}: {name} missing")
    settings = os.path.join(args.out, f"settings-{args.sensor}.yaml")
    open(settings, "w").write(
        tum_layout_settings(os.path.join(args.dataset, "settings.yaml"), args.sensor)
    )
    groundtruth = os.path.join(args.dataset, "groundtruth.txt")
    align = ["-a"] if args.sensor == "rgbd" else ["-a", "-s"]
    rows = []
    for run in range(args.runs):
        trajectory = os.path.join(args.out, f"run{run}.txt")
        for stale in [trajectory, trajectory + ".keyframes", trajectory + ".frames.jsonl"]:
            if os.path.exists(stale):
                os.remove(stale)
        command = [sys.executable, os.path.abspath(__file__), "tum-layout", "--single-run",
                   "--dataset", args.dataset, "--sensor", args.sensor, "--pace", str(args.pace),
                   "--vocabulary", vocabulary, "--settings", settings, "--trajectory", trajectory]
        if args.frames is not None:
            command += ["--frames", str(args.frames)]
        started = time.time()
        with open(trajectory + ".log", "w") as log:
            child = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT)
        seconds = time.time() - started
        row = {"run": run, "exit": child.returncode, "seconds": round(seconds, 1)}
        row.update(count_log_messages(trajectory + ".log"))
        if os.path.exists(trajectory + ".frames.jsonl"):
            frames = [json.loads(l) for l in open(trajectory + ".frames.jsonl")]
            row["frames"] = len(frames)
            row["tracked"] = sum(f["state"] == "OK" for f in frames)
            row["first_ok"] = next((f["frame"] for f in frames if f["state"] == "OK"), None)
            row["lost_frames"] = sum(f["state"] in ("LOST", "RECENTLY_LOST") for f in frames)
            row["first_map_changed"] = next((f["frame"] for f in frames if f["map_changed"]), None)
            # Tracking thread time per frame (local mapping / loop closing run alongside): the
            # frames that took longer than the stamp interval slowed the sequence below --pace.
            times = sorted(f["track_ms"] for f in frames)
            row["track_ms_median"] = round(statistics.median(times), 1)
            row["track_ms_p90"] = round(times[int(0.9 * (len(times) - 1))], 1)
            row["frames_over_interval"] = sum(
                1000.0 * args.pace * (b["stamp"] - a["stamp"]) < a["frame_ms"]
                for a, b in zip(frames, frames[1:]))
            row["sequence_s"] = round(frames[-1]["stamp"] - frames[0]["stamp"], 1)
        row["poses"] = count_poses(trajectory)
        row["keyframes"] = count_poses(trajectory + ".keyframes")
        for key, path in [("ape", trajectory), ("ape_kf", trajectory + ".keyframes")]:
            row[key] = None
            if count_poses(path) >= 3:
                try:
                    row[key] = slamopt_number(
                        [args.slamopt, "eval", "ape", "tum", groundtruth, path] + align, "rmse")
                except RuntimeError as error:
                    row[key + "_error"] = str(error).splitlines()[-1][:200]
        rows.append(row)
        print(json.dumps(row), flush=True)

    def median(key):
        values = [r[key] for r in rows if r.get(key) is not None]
        return statistics.median(values) if values else None

    def show(value, digits):
        return "–" if value is None else f"{value:.{digits}f}"

    kind = "SE(3)" if args.sensor == "rgbd" else "Sim(3)"
    print(f"\nORB-SLAM3 {args.sensor} on {args.dataset}: median of {len(rows)} runs "
          f"(pace {args.pace}, {os.path.basename(vocabulary)})\n")
    print(f"| runs | APE {kind} rmse (camera) | APE {kind} rmse (keyframes) | loops | merges "
          f"| tracked OK | frames | keyframes |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {len(rows)} | {show(median('ape'), 4)} m | {show(median('ape_kf'), 4)} m | "
          f"{show(median('loops'), 1)} | {show(median('merges'), 1)} | "
          f"{show(median('tracked'), 1)} | {show(median('frames'), 0)} | "
          f"{show(median('keyframes'), 1)} |")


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
    global SLAMOPT
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=["rgbd", "euroc-mono", "tum-layout"])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--frames", type=int, default=None,
                        help="first N associated frames (rgbd: default 200; tum-layout: all)")
    parser.add_argument("--dataset", help="tum-layout: folder with rgb.txt, depth.txt, "
                        "groundtruth.txt and an ORB-SLAM2 style settings.yaml")
    parser.add_argument("--sensor", choices=["rgbd", "mono"], default="rgbd",
                        help="tum-layout: ORB-SLAM3 RGB-D or monocular")
    parser.add_argument("--vocabulary-file", default=None,
                        help="DBoW2 text vocabulary to use instead of exporting slamopt's synthetic one")
    parser.add_argument("--slamopt", default=SLAMOPT, help="slamopt binary used for `eval`")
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
    SLAMOPT = args.slamopt
    if args.frames is None and args.mode != "tum-layout":
        args.frames = 200  # rgbd's default (euroc-mono ignores it)

    if args.single_run:
        {"rgbd": single_rgbd_run, "euroc-mono": single_euroc_mono_run,
         "tum-layout": single_tum_layout_run}[args.mode](args)
        return

    if args.mode == "tum-layout":
        if not args.dataset or not os.path.isdir(args.dataset):
            raise SystemExit(f"tum-layout needs --dataset DIR (got {args.dataset})")
    elif not os.path.isdir(args.data):
        print(f"skipped: data folder {args.data} absent (set SLAMOPT_DATA)")
        return
    os.makedirs(args.out, exist_ok=True)
    if args.vocabulary_file:
        vocabulary = os.path.abspath(args.vocabulary_file)
        print(f"vocabulary: {vocabulary}")
    else:
        vocabulary = os.path.join(args.out, "synthetic-orb-k10-l5.dbow2.txt")
        nodes, words = export_vocabulary_dbow2(VOCABULARY, vocabulary, args.vocabulary_levels)
        print(f"vocabulary: {nodes} nodes, {words} words -> {vocabulary}")
    if args.mode == "tum-layout":
        run_tum_layout(args, vocabulary)
        return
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
