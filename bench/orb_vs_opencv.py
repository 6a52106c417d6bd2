#!/usr/bin/env python3
"""Side-by-side ORB timing: OpenCV's ORB (cv2.ORB_create(N, 1.2, 8), one thread) against
`slamopt bench orb --json` on the same frames of a TUM sequence.

Both sides decode the frames first and time only the extraction of each frame; the median
over the frames is compared. The machine may be shared, so the two are run alternately for
several rounds and each round's ratio is printed; the summary is the median over rounds.
Each side also measures the CPU time of its thread per frame (`time.thread_time()` and
`cpu_median_ms` of `slamopt bench orb --json`), which other processes on a loaded machine
disturb much less than wall time; its ratio is printed alongside.

With `--repeat N` each round makes N passes over the frames on each side and a frame's
time is its fastest pass (other processes only ever add time).

Usage: bench/orb_vs_opencv.py [DIR] [--frames 100] [--features 1000] [--rounds 3]
       [--repeat 1] [--slamopt target/release/slamopt]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import cv2


def tum_rgb_paths(folder, frames):
    paths = []
    with open(os.path.join(folder, "rgb.txt")) as listing:
        for line in listing:
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            paths.append(os.path.join(folder, line.split()[1]))
            if len(paths) == frames:
                break
    return paths


def opencv_times(images, features, repeat):
    """Median over the frames of each frame's fastest of `repeat` passes (wall, CPU)."""
    cv2.setNumThreads(1)
    orb = cv2.ORB_create(features, 1.2, 8)
    times = [float("inf")] * len(images)
    cpu_times = [float("inf")] * len(images)
    keypoints = []
    for _ in range(repeat):
        keypoints = []
        for i, image in enumerate(images):
            start = time.perf_counter()
            cpu_start = time.thread_time()
            kps, _ = orb.detectAndCompute(image, None)
            cpu_times[i] = min(cpu_times[i], (time.thread_time() - cpu_start) * 1e3)
            times[i] = min(times[i], (time.perf_counter() - start) * 1e3)
            keypoints.append(len(kps))
    return statistics.median(times), statistics.median(cpu_times), statistics.mean(keypoints)


def slamopt_run(binary, folder, frames, features, repeat):
    out = subprocess.run(
        [binary, "bench", "orb", folder, "--frames", str(frames),
         "--features", str(features), "--repeat", str(repeat), "--json"],
        check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(here)
    data = os.environ.get("SLAMOPT_DATA", os.path.join(root, "..", "shared", "data"))
    parser = argparse.ArgumentParser()
    parser.add_argument("dir", nargs="?",
                        default=os.path.join(data, "tum", "rgbd_dataset_freiburg1_rpy"))
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--features", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=1,
                        help="passes per round; a frame's time is its fastest pass")
    parser.add_argument("--slamopt", default=os.path.join(root, "target", "release", "slamopt"))
    args = parser.parse_args()

    paths = tum_rgb_paths(args.dir, args.frames)
    images = [cv2.cvtColor(cv2.imread(p, cv2.IMREAD_COLOR), cv2.COLOR_BGR2GRAY) for p in paths]
    print(f"{len(images)} frames of {args.dir}, {args.features} features, "
          f"OpenCV {cv2.__version__}, one thread")
    ratios, cpu_ratios = [], []
    for round_index in range(args.rounds):
        cv_median, cv_cpu_median, cv_keypoints = opencv_times(images, args.features, args.repeat)
        ours = slamopt_run(args.slamopt, args.dir, args.frames, args.features, args.repeat)
        ratio = ours["median_ms"] / cv_median
        ratios.append(ratio)
        cpu_ratio = ours["cpu_median_ms"] / cv_cpu_median
        cpu_ratios.append(cpu_ratio)
        print(f"round {round_index + 1}: OpenCV median {cv_median:.3f} ms "
              f"({cv_keypoints:.0f} kp)  slamopt median {ours['median_ms']:.3f} ms "
              f"({ours['keypoints_mean']:.0f} kp)  ratio {ratio:.3f}  |  CPU medians "
              f"{cv_cpu_median:.3f} / {ours['cpu_median_ms']:.3f} ms  ratio {cpu_ratio:.3f}")
    summary = statistics.median(ratios)
    print(f"median ratio slamopt / OpenCV over {args.rounds} rounds: {summary:.3f} "
          f"({'meets' if summary <= 1.0 else 'misses'} the <= 1.0 target)")
    print(f"median CPU-time ratio over {args.rounds} rounds: "
          f"{statistics.median(cpu_ratios):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
