#!/usr/bin/env python3
"""Side-by-side pose-graph benchmark: `slamopt solve g2o --json` vs GTSAM 4.3.0's
LevenbergMarquardtOptimizer (default parameters) on the same g2o files, in one run, pinned to
one CPU core (both the Python process, which runs GTSAM, and the slamopt child).

Both sides optimise the same objective: ½ Σ eᵀΩe with Lie-log residuals
(`--residual log`), the same information policy (non-PSD Ω projected to PSD) and the first pose
held (slamopt: fixed block; GTSAM: a σ = 1e-6 prior excluded from the reported error).
Times: slamopt's `time_s` (solve only, after reading the file) and the wall time of GTSAM's
`optimize()` (after building the graph). With `--repeats N` the two sides alternate in N
rounds; the table shows median times and the median of the per-round ratios.

Usage:
  python3 bench/posegraph_vs_gtsam.py [--data DIR] [--files a,b,...] [--configs lm:ceres,lm:g2o,...]
        [--repeats N] [--no-build]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from posegraph_gtsam_common import solve as gtsam_solve  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_FILES = "sphere2500,M3500,city10000,torus3D,parking-garage,intel,ring,smallGrid3D,cubicle"
TARGETS = {"sphere2500", "M3500", "city10000", "torus3D"}


def run_slamopt(binary, path, method, schedule):
    cmd = [binary, "solve", "g2o", path, "--method", method, "--schedule", schedule,
           "--residual", "log", "--json"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True,
                         env=dict(os.environ, RAYON_NUM_THREADS="1"))
    return json.loads(out.stdout)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", default=os.path.join(
        os.environ.get("SLAMOPT_DATA", os.path.join(ROOT, "..", "shared", "data")), "posegraph"))
    parser.add_argument("--files", default=DEFAULT_FILES)
    parser.add_argument("--configs", default="lm:ceres,lm:g2o,dl:ceres,sdl:ceres")
    parser.add_argument("--repeats", type=int, default=1, help="rounds; each runs GTSAM then every slamopt config (medians reported)")
    parser.add_argument("--no-build", action="store_true")
    args = parser.parse_args()

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    if not args.no_build:
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    binary = os.path.join(ROOT, "target", "release", "slamopt")

    header = (f"{'file':<15} {'config':<10} {'slamopt cost':>14} {'GTSAM cost':>14} {'rel diff':>9} "
              f"{'it':>4} {'GT it':>5} {'slamopt s':>9} {'GTSAM s':>8} {'ratio':>6} {'termination':<20}")
    print(header)
    print("-" * len(header))
    rows = []
    print(f"load average at start: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    configs = args.configs.split(",")
    for name in args.files.split(","):
        path = os.path.join(args.data, name + ".g2o")
        # Rounds alternate the two sides (GTSAM, then every slamopt config) so that a change of
        # machine load hits both; the reported times are medians over the rounds and the ratio
        # is the median of the per-round ratios.
        gt_runs = []
        ours_runs = {config: [] for config in configs}
        for _ in range(args.repeats):
            gt_runs.append(gtsam_solve(path, "lm"))
            for config in configs:
                method, schedule = config.split(":")
                ours_runs[config].append(run_slamopt(binary, path, method, schedule))
        gt = dict(gt_runs[0], time_s=statistics.median(r["time_s"] for r in gt_runs))
        for config in configs:
            runs = ours_runs[config]
            ours = dict(runs[0], time_s=statistics.median(r["time_s"] for r in runs))
            rel = (ours["final_cost"] - gt["final_error"]) / gt["final_error"]
            ratio = statistics.median(o["time_s"] / g["time_s"] for o, g in zip(runs, gt_runs))
            mark = " *" if name in TARGETS and config == "lm:ceres" else ""
            print(f"{name:<15} {config:<10} {ours['final_cost']:>14.6f} {gt['final_error']:>14.6f} "
                  f"{rel:>9.1e} {ours['iterations']:>4} {gt['iterations']:>5} {ours['time_s']:>9.3f} "
                  f"{gt['time_s']:>8.3f} {ratio:>6.2f} {ours['termination']:<20}{mark}", flush=True)
            rows.append({"file": name, "config": config, "slamopt": runs, "gtsam": gt_runs,
                         "median_ratio": ratio})
    print(f"load average at end: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    print("\nratio = median over rounds of slamopt time / GTSAM LM time (target ≤ 0.5 at equal optimum on the * rows)")
    with open(os.path.join(ROOT, "target", "posegraph_vs_gtsam.json"), "w") as f:
        json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
