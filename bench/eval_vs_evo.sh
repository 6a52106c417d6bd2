#!/usr/bin/env bash
# Times `slamopt eval ape kitti` against `evo_ape kitti` on KITTI 00 (ground truth vs ORB-SLAM2,
# SE(3) Umeyama alignment, 4541 index-matched poses) in the same run, and prints both mean
# wall times and the ratio slamopt/evo. Target: ratio <= 0.05.
#
#   bench/eval_vs_evo.sh                 # needs evo_ape on PATH (pip install evo==1.38.1)
#   EVO_BIN=/path/to/venv/bin SLAMOPT_DATA=/path/to/shared/data RUNS=20 bench/eval_vs_evo.sh
#
# Uses hyperfine when installed (apt-get install hyperfine), else a date +%s.%N loop.
set -euo pipefail

crate="$(cd "$(dirname "$0")/.." && pwd)"
data="${SLAMOPT_DATA:-$crate/../shared/data}"
dir="$data/trajectories/evo"
runs="${RUNS:-20}"
evo_ape="${EVO_BIN:+$EVO_BIN/}evo_ape"
command -v "$evo_ape" >/dev/null || { echo "evo_ape not found: pip install evo==1.38.1 or set EVO_BIN" >&2; exit 2; }
[ -f "$dir/KITTI_00_gt.txt" ] || { echo "KITTI_00_gt.txt not found under $dir (set SLAMOPT_DATA)" >&2; exit 2; }
export MPLBACKEND=Agg

(cd "$crate" && cargo build --release --quiet)
slamopt="$crate/target/release/slamopt"
ref="$dir/KITTI_00_gt.txt"
est="$dir/KITTI_00_ORB.txt"
slamopt_cmd="$slamopt eval ape kitti $ref $est -a"
evo_cmd="$evo_ape kitti $ref $est -a --no_warnings"

# Same numbers first (rmse to 6 decimals, as evo prints it).
ours=$($slamopt_cmd | awk '$1 == "rmse" {print $2}')
theirs=$($evo_cmd | awk '$1 == "rmse" {print $2}')
echo "rmse: slamopt $ours, evo $theirs"
[ "$ours" = "$theirs" ] || { echo "results differ" >&2; exit 1; }

if command -v hyperfine >/dev/null; then
    json="$(mktemp)"
    hyperfine --warmup 3 --runs "$runs" --export-json "$json" -N \
        --command-name slamopt "$slamopt_cmd" --command-name evo_ape "$evo_cmd" >&2
    python3 - "$json" <<'PY'
import json, sys
results = {r["command"]: r for r in json.load(open(sys.argv[1]))["results"]}
s, e = results["slamopt"]["mean"], results["evo_ape"]["mean"]
print(f"slamopt eval ape kitti -a: {s * 1000:.2f} ms (mean of {len(results['slamopt']['times'])})")
print(f"evo_ape kitti -a:          {e * 1000:.2f} ms (mean of {len(results['evo_ape']['times'])})")
print(f"ratio slamopt/evo: {s / e:.4f} (target <= 0.05)")
PY
    rm -f "$json"
else
    time_of() {
        local start end
        start=$(date +%s.%N)
        for _ in $(seq "$runs"); do "$@" >/dev/null; done
        end=$(date +%s.%N)
        echo "($end - $start) / $runs" | bc -l
    }
    s=$(time_of $slamopt_cmd)
    e=$(time_of $evo_cmd)
    printf 'slamopt eval ape kitti -a: %.2f ms (mean of %d)\n' "$(echo "$s * 1000" | bc -l)" "$runs"
    printf 'evo_ape kitti -a:          %.2f ms (mean of %d)\n' "$(echo "$e * 1000" | bc -l)" "$runs"
    printf 'ratio slamopt/evo: %.4f (target <= 0.05)\n' "$(echo "$s / $e" | bc -l)"
fi
