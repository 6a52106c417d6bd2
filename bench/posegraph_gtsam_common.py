"""Shared helpers for the pose-graph GTSAM scripts: a g2o reader with slamopt's information
policy (non-PSD information projected to the nearest PSD matrix by clamping negative
eigenvalues to zero) and GTSAM graph construction with Lie-log BetweenFactors.

Used by `posegraph_vs_gtsam_reference.py` (writes the checked-in reference numbers) and
`posegraph_vs_gtsam.py` (the side-by-side benchmark)."""

import time

import numpy as np
import gtsam


def upper_to_symmetric(values, n):
    """g2o stores the upper triangle of the information matrix row by row."""
    m = np.zeros((n, n))
    k = 0
    for r in range(n):
        for c in range(r, n):
            m[r, c] = values[k]
            m[c, r] = values[k]
            k += 1
    return m


def project_psd(m):
    """Nearest PSD matrix (Frobenius): clamp negative eigenvalues to 0. Returns (sqrt_info, changed)."""
    w, v = np.linalg.eigh(m)
    changed = bool(w.min() < 0.0)
    w = np.clip(w, 0.0, None)
    sqrt_info = np.diag(np.sqrt(w)) @ v.T
    return sqrt_info, changed


def read_g2o(path):
    """Returns (is3d, vertices {id: storage list}, edges [(i, j, meas storage, info ndarray)])."""
    vertices, edges = {}, []
    is3d = None
    with open(path) as f:
        for line in f:
            tok = line.split()
            if not tok:
                continue
            tag = tok[0]
            if tag == "VERTEX_SE3:QUAT":
                vertices[int(tok[1])] = [float(x) for x in tok[2:9]]
                is3d = True
            elif tag == "VERTEX_SE2":
                vertices[int(tok[1])] = [float(x) for x in tok[2:5]]
                is3d = False
            elif tag == "EDGE_SE3:QUAT":
                meas = [float(x) for x in tok[3:10]]
                info = upper_to_symmetric([float(x) for x in tok[10:31]], 6)
                edges.append((int(tok[1]), int(tok[2]), meas, info))
                is3d = True
            elif tag == "EDGE_SE2":
                meas = [float(x) for x in tok[3:6]]
                info = upper_to_symmetric([float(x) for x in tok[6:12]], 3)
                edges.append((int(tok[1]), int(tok[2]), meas, info))
                is3d = False
    return is3d, vertices, edges


def pose3(s):
    tx, ty, tz, qx, qy, qz, qw = s
    return gtsam.Pose3(gtsam.Rot3.Quaternion(qw, qx, qy, qz), np.array([tx, ty, tz]))


def pose2(s):
    return gtsam.Pose2(s[0], s[1], s[2])


def build_graph(path):
    """GTSAM graph (BetweenFactors, no prior) + initial values + first id + non-PSD count.

    g2o's SE3 information is ordered [t, q]; GTSAM's Pose3 tangent is [ω, v], so the blocks
    are swapped exactly as gtsam.readG2o does."""
    is3d, vertices, edges = read_g2o(path)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    non_psd = 0
    for vid, s in vertices.items():
        values.insert(vid, pose3(s) if is3d else pose2(s))
    for i, j, meas, info in edges:
        if is3d:
            p = np.zeros((6, 6))
            p[0:3, 3:6] = np.eye(3)
            p[3:6, 0:3] = np.eye(3)
            info = p @ info @ p.T
        sqrt_info, changed = project_psd(info)
        non_psd += int(changed)
        model = gtsam.noiseModel.Gaussian.SqrtInformation(sqrt_info)
        if is3d:
            graph.add(gtsam.BetweenFactorPose3(i, j, pose3(meas), model))
        else:
            graph.add(gtsam.BetweenFactorPose2(i, j, pose2(meas), model))
    first = min(vertices)
    return is3d, graph, values, first, non_psd


def solve(path, method, max_iterations=100, relative_tolerance=None):
    """Runs GTSAM `method` (lm, gn, dl) with default parameters (or the given relative and
    absolute error tolerance), the first pose held by a tight prior (σ = 1e-6). Returns a dict
    with errors (between factors only), iterations, time."""
    is3d, graph, values, first, non_psd = build_graph(path)
    between_only = gtsam.NonlinearFactorGraph(graph)
    if is3d:
        prior = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
        graph.add(gtsam.PriorFactorPose3(first, values.atPose3(first), prior))
    else:
        prior = gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)
        graph.add(gtsam.PriorFactorPose2(first, values.atPose2(first), prior))
    initial_error = between_only.error(values)
    t0 = time.perf_counter()
    status = "ok"
    try:
        params = {"lm": gtsam.LevenbergMarquardtParams, "gn": gtsam.GaussNewtonParams,
                  "dl": gtsam.DoglegParams}[method]()
        params.setMaxIterations(max_iterations)
        if relative_tolerance is not None:
            params.setRelativeErrorTol(relative_tolerance)
            params.setAbsoluteErrorTol(relative_tolerance)
        optimizer = {"lm": gtsam.LevenbergMarquardtOptimizer, "gn": gtsam.GaussNewtonOptimizer,
                     "dl": gtsam.DoglegOptimizer}[method]
        opt = optimizer(graph, values, params)
        result = opt.optimize()
        iterations = opt.iterations()
    except RuntimeError as exc:  # IndeterminateLinearSystem and friends
        # GTSAM's messages start with a blank line; keep the exception type and first text line.
        text = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
        result, iterations, status = values, -1, f"error: {type(exc).__name__}: {text}"
    elapsed = time.perf_counter() - t0
    final_error = between_only.error(result)
    return {
        "initial_error": initial_error,
        "final_error": final_error,
        "iterations": iterations,
        "time_s": elapsed,
        "status": status,
        "non_psd_information": non_psd,
    }
