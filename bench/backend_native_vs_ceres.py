#!/usr/bin/env python3
"""Native engine vs the real-Ceres backend on identical problems: the BAL files, the 3-D and
2-D pose graphs of $SLAMOPT_DATA, and a captured synthetic local BA (examples/local_ba_bench.rs).

Each row solves the same file twice with the same method, Ceres' rules and the same iteration
limit: `--backend native --schedule ceres` (slamopt's engine) and `--backend ceres` (Ceres 2.2
through the ceres-solver crate). Times are the minimum of --repeat runs of the solve's own
report (native: total including structure analysis; ceres: the whole backend call, i.e. the
translation into a Ceres problem, Ceres' preprocessor, minimizer and the read-back), one thread.

Usage: SLAMOPT_DATA=/work/shared/data python3 bench/backend_native_vs_ceres.py [--repeat 3]
(builds `slamopt` and the local BA example with `--features ceres` first).
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = ROOT / "target" / "release" / "slamopt"


TIMEOUT_S = 300


def run_json(args):
    out = subprocess.run([str(BIN), *args, "--json"], check=True, capture_output=True, text=True,
                         timeout=TIMEOUT_S)
    return json.loads(out.stdout)


def best(args, repeat, time_key):
    """The fastest of `repeat` runs, or None when a run exceeds TIMEOUT_S."""
    try:
        runs = [run_json(args) for _ in range(repeat)]
    except subprocess.TimeoutExpired:
        return None
    return min(runs, key=lambda r: r[time_key])


def show(row):
    name, method, linear, native, ceres, scale = row
    def cells(r):
        if r is None:
            return f"{'timeout':>18} {'':>4} {'>' + str(TIMEOUT_S):>9}"
        return f"{r['final_cost']:>18.6f} {r['iterations']:>4} {r[scale[0]] * scale[1]:>9.3f}"
    ratio = (ceres[scale[0]] / native[scale[0]]) if native and ceres else float("nan")
    print(f"{name:<26} {method:<6} {linear:<16} {cells(native)} {cells(ceres)} {ratio:>12.2f}",
          flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    options = parser.parse_args()
    data = Path(os.environ.get("SLAMOPT_DATA", ROOT.parent / "shared" / "data"))
    subprocess.run(
        ["cargo", "build", "--release", "--quiet", "--features", "ceres", "--bin", "slamopt",
         "--example", "local_ba_bench"],
        cwd=ROOT, check=True)
    print(f"{'problem':<26} {'method':<6} {'linear':<16} {'native cost':>18} {'it':>4} "
          f"{'native s':>9} {'ceres cost':>18} {'it':>4} {'ceres s':>9} {'ceres/native':>12}",
          flush=True)
    bal_runs = [("problem-21-11315-pre.txt", m) for m in ["lm", "dl", "sdl"]]
    bal_runs += [("problem-39-18060-pre.txt", "lm"), ("problem-49-7776-pre.txt", "lm")]
    for name, method in bal_runs:
        path = data / "bal" / name
        if not path.exists():
            print(f"skipping {path}: not found", file=sys.stderr)
            continue
        common = ["solve", "bal", str(path), "--method", method, "--linear", "sparse-schur",
                  "--threads", "1"]
        native = best(common + ["--backend", "native"], options.repeat, "time_s")
        ceres = best(common + ["--backend", "ceres"], options.repeat, "time_s")
        show((name, method, "sparse-schur", native, ceres, ("time_s", 1.0)))
    for name in ["parking-garage.g2o", "sphere2500.g2o", "intel.g2o", "M3500.g2o"]:
        path = data / "posegraph" / name
        if not path.exists():
            print(f"skipping {path}: not found", file=sys.stderr)
            continue
        common = ["solve", "g2o", str(path), "--method", "lm", "--schedule", "ceres",
                  "--linear", "sparse-cholesky", "--max-iters", "100", "--threads", "1"]
        native = best(common + ["--backend", "native"], options.repeat, "time_s")
        ceres = best(common + ["--backend", "ceres"], options.repeat, "time_s")
        show((name, "lm", "sparse-cholesky", native, ceres, ("time_s", 1.0)))
    capture = ROOT / "target" / "local_ba_bench.json"
    subprocess.run([str(ROOT / "target" / "release" / "examples" / "local_ba_bench"), str(capture)],
                   check=True, capture_output=True)
    for method in ["lm", "dl", "sdl"]:
        common = ["replay", str(capture), "--method", method, "--schedule", "ceres",
                  "--threads", "1"]
        native = best(common + ["--backend", "native"], options.repeat, "time_ms")
        ceres = best(common + ["--backend", "ceres"], options.repeat, "time_ms")
        show(("captured local_ba", method, "sparse-schur", native, ceres, ("time_ms", 1e-3)))


if __name__ == "__main__":
    main()
