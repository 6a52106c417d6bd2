#!/usr/bin/env python3
"""Writes tests/posegraph_gtsam_reference.json: GTSAM 4.3.0 optima (½Σ eᵀΩe, Lie-log
BetweenFactors, the same non-PSD information policy as slamopt) for the pose graphs whose
reference numbers the data README holds back (torus3D, cubicle, city10000) plus the README
ones as a cross-check: LM, GN and dogleg with GTSAM's default parameters, a tight-tolerance LM
run (relative/absolute error tolerance 1e-12) for the held-back graphs and the four graphs
the data README gives no numbers for (tinyGrid3D, MIT, ais2klinik, sphere_bignoise_vertex3;
those converged runs may take up to 2000 iterations), and the first Gauss-Newton iterate of
every graph.

Usage: python3 bench/posegraph_vs_gtsam_reference.py [DATA_DIR] [--files A,B,...]
(default $SLAMOPT_DATA/posegraph). With --files only those graphs are re-run and merged into
the existing JSON; the other entries are kept.
"""

import json
import os
import sys

import gtsam

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from posegraph_gtsam_common import solve  # noqa: E402

TIGHT = {"torus3D", "cubicle", "city10000", "tinyGrid3D", "MIT", "ais2klinik",
         "sphere_bignoise_vertex3"}
# Iteration cap of the tight run: GTSAM's LM needs hundreds of iterations on the noisy graphs.
TIGHT_ITERATIONS = {"MIT": 2000, "ais2klinik": 2000, "sphere_bignoise_vertex3": 2000}
FILES = ["torus3D", "cubicle", "city10000", "sphere2500", "parking-garage", "smallGrid3D",
         "M3500", "intel", "ring", "tinyGrid3D", "MIT", "ais2klinik", "sphere_bignoise_vertex3"]


def main():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    args = sys.argv[1:]
    files = FILES
    if "--files" in args:
        at = args.index("--files")
        files = args[at + 1].split(",")
        del args[at:at + 2]
    data = args[0] if args else os.path.join(
        os.environ.get("SLAMOPT_DATA", os.path.join(root, "..", "shared", "data")), "posegraph")
    target = os.path.join(root, "tests", "posegraph_gtsam_reference.json")
    out = {"gtsam_version": gtsam.__version__ if hasattr(gtsam, "__version__") else "4.3.0",
           "convention": "cost = 1/2 sum e^T Omega e, e = Log(Z^-1 Xi^-1 Xj); non-PSD Omega "
                         "projected by clamping negative eigenvalues to 0; first pose prior sigma 1e-6 "
                         "(excluded from the cost)",
           "files": {}}
    if files is not FILES and os.path.exists(target):
        with open(target) as f:
            out["files"] = json.load(f)["files"]
    for name in files:
        path = os.path.join(data, name + ".g2o")
        entry = {}
        for method in ["lm", "gn", "dl"]:
            r = solve(path, method)
            print(name, method, r, flush=True)
            entry[method] = r
        # GTSAM's default tolerances (1e-5 relative) stop short of the optimum on the hard
        # graphs; the converged optimum comes from a tight run.
        if name in TIGHT:
            r = solve(path, "lm", max_iterations=TIGHT_ITERATIONS.get(name, 1000),
                      relative_tolerance=1e-12)
            print(name, "lm_tight", r, flush=True)
            entry["lm_tight"] = r
        # The first Gauss-Newton iterate from the odometry start (GTSAM's GN stops there on
        # torus3D and cubicle because the error increases).
        r = solve(path, "gn", max_iterations=1)
        entry["gn_first_iterate"] = r
        out["files"][name] = entry
    with open(target, "w") as f:
        json.dump(out, f, indent=2, sort_keys=True)
        f.write("\n")
    print("wrote", target)


if __name__ == "__main__":
    main()
