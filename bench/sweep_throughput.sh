#!/usr/bin/env bash
# Sweep throughput: the same 8 runs (the default configuration, 8 repeats, on the synthetic desk
# sequence) with --jobs 1 and with --jobs 2; prints both wall times and their ratio.
#
#   bench/sweep_throughput.sh [FRAMES]     (default 150 = the default dataset's length)
#
# Needs a release build (cargo build --release). Writes only under $TMPDIR (or /tmp).
set -euo pipefail
cd "$(dirname "$0")/.."
frames="${1:-150}"
bin=target/release/slamopt
work="$(mktemp -d "${TMPDIR:-/tmp}/slamopt-sweep-bench.XXXXXX")"
trap 'rm -rf "$work"' EXIT

"$bin" dataset synth "$work/desk" --scene desk --frames "$frames" --seed 0 >/dev/null 2>&1

run() {
  local jobs="$1"
  local start end
  start=$(date +%s.%N)
  "$bin" sweep --grid 'pose.method=lm' --repeats 8 --jobs "$jobs" \
    --datasets "$work/desk" --db "$work/jobs$jobs.sqlite" >"$work/jobs$jobs.txt" 2>"$work/jobs$jobs.err"
  end=$(date +%s.%N)
  echo "$end - $start" | bc -l
}

echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
t1=$(run 1)
t2=$(run 2)
echo "load after:  $(cut -d' ' -f1-3 /proc/loadavg)"
printf 'frames per run: %s, runs: 8\n' "$frames"
printf -- '--jobs 1: %.1f s\n' "$t1"
printf -- '--jobs 2: %.1f s\n' "$t2"
printf 'ratio (jobs 1 / jobs 2): %.2f\n' "$(echo "$t1 / $t2" | bc -l)"
cat "$work/jobs2.txt"
