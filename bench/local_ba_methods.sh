#!/usr/bin/env bash
# Times every method × schedule on one captured synthetic local BA of realistic size
# (20 local + 6 fixed keyframes, 3000 points, ≈ 20000 observations, 30 % stereo, 2 % planted
# outliers): writes the capture with examples/local_ba_bench.rs, then replays it with
# `slamopt replay --all-methods` (release build). Usage: bench/local_ba_methods.sh [CAPTURE.json]
set -euo pipefail
cd "$(dirname "$0")/.."
capture="${1:-target/local_ba_bench.json}"
cargo build --release --quiet --bin slamopt --example local_ba_bench
./target/release/examples/local_ba_bench "$capture"
./target/release/slamopt replay "$capture" --all-methods
