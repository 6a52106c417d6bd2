#!/usr/bin/env bash
# Tracking time of the SLAM system on TUM fr1_rpy (200 frames, RGB-D), deterministic mode,
# release build, one core (`taskset -c 0`, `RAYON_NUM_THREADS=1`): prints the JSON statistics
# of examples/slam_run.rs (tracking_ms median / p90 / mean / max, APE against the ground truth).
# Targets (issue 8): median ≤ 15 ms, p90 ≤ 25 ms. Usage:
#   SLAMOPT_DATA=/path/to/shared/data bench/slam_tracking_time.sh [RUNS]
set -euo pipefail
cd "$(dirname "$0")/.."
data="${SLAMOPT_DATA:-../shared/data}"
sequence="$data/tum/rgbd_dataset_freiburg1_rpy"
if [ ! -d "$sequence" ]; then
    echo "skipping: $sequence not found (set SLAMOPT_DATA to the shared data folder)" >&2
    exit 0
fi
runs="${1:-1}"
cargo build --release --quiet --example slam_run
# Two placements, both with a single-threaded tracking step (RAYON_NUM_THREADS=1):
#   pinned: the whole process on core 0, so the PNG-decoding thread competes with tracking;
#   free:   the decoding thread may use the second core, as ORB-SLAM2's loader runs outside
#           the timed TrackRGBD call.
for _ in $(seq "$runs"); do
    echo "# pinned (taskset -c 0)"
    RAYON_NUM_THREADS=1 taskset -c 0 ./target/release/examples/slam_run "$sequence" \
        --sensor rgbd --mode deterministic --groundtruth "$sequence/groundtruth.txt"
    echo "# free (decoding thread on the other core)"
    RAYON_NUM_THREADS=1 ./target/release/examples/slam_run "$sequence" \
        --sensor rgbd --mode deterministic --groundtruth "$sequence/groundtruth.txt"
done
