#!/usr/bin/env python3
"""Writes datasets/example/grid3d.g2o: slamopt's own small synthetic 3-D pose graph.

A robot walks a 4x4x3 lattice of poses (48 vertices) in boustrophedon order; odometry edges
join consecutive poses and loop edges join lattice neighbours. Measurements are the true
relative poses perturbed by Gaussian noise (sigma 0.05 m, 0.02 rad); the initial estimate is
dead reckoning of the noisy odometry. Deterministic (fixed seed); standard library only.
"""
import math
import random
import sys


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_rot(q, v):
    x, y, z, w = q
    p = quat_mul(quat_mul(q, (v[0], v[1], v[2], 0.0)), (-x, -y, -z, w))
    return p[:3]


def quat_inv(q):
    return (-q[0], -q[1], -q[2], q[3])


def compose(a, b):
    ta, qa = a
    tb, qb = b
    r = quat_rot(qa, tb)
    return ((ta[0] + r[0], ta[1] + r[1], ta[2] + r[2]), quat_mul(qa, qb))


def inverse(a):
    t, q = a
    qi = quat_inv(q)
    r = quat_rot(qi, t)
    return ((-r[0], -r[1], -r[2]), qi)


def exp_rot(w):
    th = math.sqrt(sum(c * c for c in w))
    if th < 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    s = math.sin(th / 2) / th
    return (w[0] * s, w[1] * s, w[2] * s, math.cos(th / 2))


def noisy(rel, rng, st, sr):
    t, q = rel
    dq = exp_rot([rng.gauss(0, sr) for _ in range(3)])
    return ((t[0] + rng.gauss(0, st), t[1] + rng.gauss(0, st), t[2] + rng.gauss(0, st)),
            quat_mul(q, dq))


def main(path):
    rng = random.Random(20261213)
    nx, ny, nz = 4, 4, 3
    order = []
    for k in range(nz):
        for j in range(ny):
            row = range(nx) if (j + k) % 2 == 0 else reversed(range(nx))
            for i in row:
                order.append((i, j, k))
    index = {cell: n for n, cell in enumerate(order)}
    truth = []
    for n, (i, j, k) in enumerate(order):
        yaw = 0.3 * math.sin(0.7 * n)
        truth.append(((1.0 * i, 1.0 * j, 1.0 * k), exp_rot((0.0, 0.0, yaw))))
    edges = []
    for n in range(len(order) - 1):
        edges.append((n, n + 1))
    for (i, j, k), n in index.items():
        for d in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
            m = index.get((i + d[0], j + d[1], k + d[2]))
            if m is not None and abs(m - n) > 1:
                edges.append((min(n, m), max(n, m)))
    st, sr = 0.05, 0.02
    meas = {}
    for a, b in edges:
        meas[(a, b)] = noisy(compose(inverse(truth[a]), truth[b]), rng, st, sr)
    est = [truth[0]]
    for n in range(len(order) - 1):
        est.append(compose(est[-1], meas[(n, n + 1)]))
    info_t, info_r = 1.0 / st ** 2, 1.0 / sr ** 2
    diag = [info_t] * 3 + [info_r] * 3
    with open(path, "w", encoding="ascii") as f:
        for n, (t, q) in enumerate(est):
            f.write("VERTEX_SE3:QUAT %d %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n" % ((n,) + t + q))
        for (a, b), (t, q) in meas.items():
            upper = []
            for r in range(6):
                for c in range(r, 6):
                    upper.append(diag[r] if r == c else 0.0)
            f.write("EDGE_SE3:QUAT %d %d %.9f %.9f %.9f %.9f %.9f %.9f %.9f %s\n"
                    % ((a, b) + t + q + (" ".join("%g" % v for v in upper),)))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "datasets/example/grid3d.g2o")
