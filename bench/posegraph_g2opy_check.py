#!/usr/bin/env python3
"""Cross-checks slamopt's g2o schedules against real g2o (g2opy 2.3.0) on one graph: runs
g2o's OptimizationAlgorithmLevenberg (τ = 1e-5, λ₀ = τ·max diag H; the default), its
Gauss-Newton (`gn`) or its dogleg (`dl`) and prints χ² per iteration (g2o's verbose output,
stderr) and the final χ², to compare with
`slamopt solve g2o FILE --method lm|gn|dl --schedule g2o --residual g2o`.

Usage: python3 bench/posegraph_g2opy_check.py FILE [ITERATIONS] [lm|gn|dl]
"""

import sys
import time

import g2opy as g2o


def main():
    path = sys.argv[1]
    iterations = int(sys.argv[2]) if len(sys.argv) > 2 else 50
    algorithm = {"lm": g2o.OptimizationAlgorithmLevenberg,
                 "gn": g2o.OptimizationAlgorithmGaussNewton,
                 "dl": g2o.OptimizationAlgorithmDogleg}[sys.argv[3] if len(sys.argv) > 3 else "lm"]
    optimizer = g2o.SparseOptimizer()
    solver = g2o.BlockSolverX(g2o.LinearSolverEigenX())
    optimizer.set_algorithm(algorithm(solver))
    optimizer.load(path)
    first = min(v for v in optimizer.vertices())
    optimizer.vertex(first).set_fixed(True)
    optimizer.initialize_optimization()
    optimizer.compute_active_errors()
    print(f"initial chi2 {optimizer.chi2():.9e}", flush=True)
    # One optimize(N) call (g2o recomputes λ₀ at the start of every call); g2o's verbose
    # output prints chi2 and λ per iteration on stderr.
    optimizer.set_verbose(True)
    t0 = time.perf_counter()
    optimizer.optimize(iterations)
    optimizer.compute_active_errors()
    print(f"final chi2 {optimizer.chi2()!r} after {time.perf_counter() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    main()
