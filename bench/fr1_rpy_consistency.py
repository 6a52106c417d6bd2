#!/usr/bin/env python3
"""Data-side check of TUM fr1_rpy, independent of slamopt (OpenCV only).

For frame pairs of `tum/rgbd_dataset_freiburg1_rpy` it matches OpenCV ORB features (1000,
scale 1.2, 8 levels; brute-force Hamming with cross-check, distance < 50), back-projects the
first frame's keypoints with its depth (DepthMapFactor 5000, TUM1 intrinsics and distortion,
as slamopt and ORB-SLAM2 do) and reports how many matches reproject within 2.45 px (the
level-0 radius of ORB-SLAM2's χ² 5.991 test)

- under the ground-truth relative pose (`groundtruth.txt`, nearest stamp), and
- under the PnP-RANSAC pose of the matches themselves,

with the ground-truth angular velocity. The PnP column is the share of matches that one rigid
pose explains at ORB-SLAM2's level-0 bound: below 0.5 on the fast, blurred pairs. The
ground-truth column is lower still on every fast pair because it also carries the
ground-truth / camera time alignment (3 ms at 100 °/s is 0.3°, ≈ 2.7 px): it is no test of
slamopt, only a warning against reading per-frame rotation errors off the ground truth. Usage:

    SLAMOPT_DATA=/work/shared/data python3 bench/fr1_rpy_consistency.py
"""

import os
import sys

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

K = np.array([[517.306408, 0, 318.643040], [0, 516.469215, 255.313989], [0, 0, 1]])
DIST = np.array([0.262383, -0.953104, -0.005358, 0.002628, 1.163314])
DEPTH_FACTOR = 5000.0
PIXEL_BOUND = 2.45  # sqrt(5.991)
PAIRS = [(0, 1), (1, 2), (30, 31), (60, 61), (100, 101), (112, 113), (150, 151)]


def read_list(path):
    with open(path) as f:
        return [line.split() for line in f if line.strip() and not line.startswith("#")]


def main():
    root = os.environ.get("SLAMOPT_DATA", "../shared/data")
    seq = os.path.join(root, "tum", "rgbd_dataset_freiburg1_rpy")
    if not os.path.isdir(seq):
        print(f"skipping: {seq} not found (set SLAMOPT_DATA)", file=sys.stderr)
        return 0
    rgb = read_list(os.path.join(seq, "rgb.txt"))
    depth = read_list(os.path.join(seq, "depth.txt"))
    depth_stamps = np.array([float(d[0]) for d in depth])
    gt = np.loadtxt(os.path.join(seq, "groundtruth.txt"))
    orb = cv2.ORB_create(1000, 1.2, 8)

    def twc(stamp):
        row = gt[np.argmin(np.abs(gt[:, 0] - stamp))]
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(row[4:8]).as_matrix()
        m[:3, 3] = row[1:4]
        return m

    def load(i):
        grey = cv2.imread(os.path.join(seq, rgb[i][1]), cv2.IMREAD_GRAYSCALE)
        j = np.argmin(np.abs(depth_stamps - float(rgb[i][0])))
        raw = cv2.imread(os.path.join(seq, depth[j][1]), cv2.IMREAD_UNCHANGED)
        keypoints, descriptors = orb.detectAndCompute(grey, None)
        return keypoints, descriptors, raw.astype(np.float64) / DEPTH_FACTOR

    def undistort(pt, to_pixels):
        arr = np.array([[pt]], np.float32)
        out = cv2.undistortPoints(arr, K, DIST, P=K) if to_pixels else cv2.undistortPoints(arr, K, DIST)
        return out[0, 0]

    print("pair     ang.vel  matches  within 2.45 px: GT pose  PnP pose")
    for a, b in PAIRS:
        k0, d0, z0 = load(a)
        k1, d1, _ = load(b)
        matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d0, d1)
        points, pixels = [], []
        for m in matches:
            if m.distance >= 50:
                continue
            p = k0[m.queryIdx].pt
            z = z0[int(p[1]), int(p[0])]
            if z <= 0:
                continue
            n = undistort(p, False)
            points.append([n[0] * z, n[1] * z, z])
            pixels.append(undistort(k1[m.trainIdx].pt, True))
        points, pixels = np.array(points), np.array(pixels)
        t_ba = np.linalg.inv(twc(float(rgb[b][0]))) @ twc(float(rgb[a][0]))
        rvec, _ = cv2.Rodrigues(t_ba[:3, :3])
        proj, _ = cv2.projectPoints(points, rvec, t_ba[:3, 3], K, None)
        gt_fraction = np.mean(np.linalg.norm(proj[:, 0] - pixels, axis=1) < PIXEL_BOUND)
        ok, rv, tv, inliers = cv2.solvePnPRansac(
            points, pixels, K, None, reprojectionError=PIXEL_BOUND, iterationsCount=500
        )
        pnp_fraction = 0.0 if inliers is None else len(inliers) / len(points)
        dt = float(rgb[b][0]) - float(rgb[a][0])
        angle = np.degrees(np.linalg.norm(Rotation.from_matrix(t_ba[:3, :3]).as_rotvec()))
        print(
            f"{a:3d}-{b:<3d}  {angle / dt:5.0f}°/s  {len(points):6d}  "
            f"{gt_fraction:20.2f}  {pnp_fraction:8.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
