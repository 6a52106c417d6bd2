#!/usr/bin/env python3
"""Per-frame comparison of trajectories on TUM fr1_rpy: translational RPE of each consecutive
frame pair (evo's `rpe --delta 1` per pair: |trans((Q_i^-1 Q_j)^-1 (P_i^-1 P_j))|), for
several estimates side by side, and the Pearson correlation of those per-pair errors between
estimates (do slamopt and ORB-SLAM3 fail on the same frames?).

Usage: python3 bench/orbslam3_per_frame.py GROUNDTRUTH EST1 [EST2 ...]
(run bench/orbslam3_reference.py first for the ORB-SLAM3 trajectories)."""
import sys

import numpy as np


def read_tum(path):
    stamps, poses = [], []
    for number, line in enumerate(open(path), 1):
        if not line.strip() or line[0] == "#":
            continue
        fields = line.split()
        if len(fields) != 8:
            raise SystemExit(f"{path}:{number}: expected 8 fields, got {len(fields)}")
        t, x, y, z, qx, qy, qz, qw = map(float, fields)
        q = np.array([qw, qx, qy, qz]) / np.linalg.norm([qw, qx, qy, qz])
        w, a, b, c = q
        rotation = np.array([
            [1 - 2 * (b * b + c * c), 2 * (a * b - c * w), 2 * (a * c + b * w)],
            [2 * (a * b + c * w), 1 - 2 * (a * a + c * c), 2 * (b * c - a * w)],
            [2 * (a * c - b * w), 2 * (b * c + a * w), 1 - 2 * (a * a + b * b)],
        ])
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rotation, [x, y, z]
        stamps.append(t)
        poses.append(pose)
    return np.array(stamps), poses


def per_pair_rpe(groundtruth, estimate):
    """Per consecutive estimate pose: (stamp, translational RPE, ground-truth step) with
    evo's association (nearest ground-truth stamp within 0.01 s)."""
    gt_stamps, gt_poses = groundtruth
    stamps, poses = estimate
    matched = []
    for t, pose in zip(stamps, poses):
        nearest = int(np.argmin(np.abs(gt_stamps - t)))
        if abs(gt_stamps[nearest] - t) < 0.01:
            matched.append((t, pose, gt_poses[nearest]))
    rows = []
    for (t0, p0, q0), (t1, p1, q1) in zip(matched, matched[1:]):
        relative_estimate = np.linalg.inv(p0) @ p1
        relative_truth = np.linalg.inv(q0) @ q1
        error = np.linalg.inv(relative_truth) @ relative_estimate
        rows.append((t1, np.linalg.norm(error[:3, 3]), np.linalg.norm(relative_truth[:3, 3])))
    return rows


def main():
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    groundtruth = read_tum(sys.argv[1])
    series = {path: per_pair_rpe(groundtruth, read_tum(path)) for path in sys.argv[2:]}
    names = list(series)
    stamps = sorted(set.intersection(*(set(r[0] for r in rows) for rows in series.values())))
    table = {name: {r[0]: r[1] for r in series[name]} for name in names}
    matrix = np.array([[table[name][t] for t in stamps] for name in names])
    print(f"{len(stamps)} common frame pairs")
    for name, row in zip(names, matrix):
        print(f"{name}: rmse {np.sqrt(np.mean(row ** 2)):.4f} m, median {np.median(row):.4f} m, "
              f"p90 {np.percentile(row, 90):.4f} m")
    print("Pearson correlation of per-pair errors:")
    correlation = np.corrcoef(matrix)
    for name, row in zip(names, correlation):
        print(" ".join(f"{v:5.2f}" for v in row), name)
    worst = np.argsort(-matrix.mean(axis=0))[:10]
    gt_step = {r[0]: r[2] for r in series[names[0]]}
    print("the 10 pairs with the largest mean error (index, stamp, gt step, errors):")
    for index in sorted(worst):
        t = stamps[index]
        print(f"  {index + 1:4d} {t:.6f} gt {gt_step[t]:.4f} m  " +
              " ".join(f"{v:.4f}" for v in matrix[:, index]))


if __name__ == "__main__":
    main()
