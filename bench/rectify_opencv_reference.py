#!/usr/bin/env python3
"""Reference values of OpenCV's stereo rectification for tests/dataset_rectify.rs.

Reads mav0/cam0|cam1/sensor.yaml of a EuRoC sequence, runs cv2.stereoRectify
(CALIB_ZERO_DISPARITY, alpha 0), cv2.initUndistortRectifyMap (CV_32F) and cv2.remap
(INTER_LINEAR, border constant 0) on the first stereo pair, and prints the numbers the Rust test
embeds (with --orbslam2: the left grid rectified with ORB-SLAM2's published LEFT matrices
instead). With --compare LEFT.png RIGHT.png (written by `cargo run --release --example
rectify_euroc`) it compares slamopt's rectified images with OpenCV's on every pixel.

    python3 bench/rectify_opencv_reference.py /work/shared/data/euroc/V1_01_easy_micro
"""
import glob
import os
import sys

import cv2
import numpy as np


def sensor(path):
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    # sensor.yaml is YAML 1.0 with plain lists; parse the few fields by hand.
    text = open(path).read()
    fs.release()

    def numbers(key):
        start = text.index(key + ":")
        body = text[start + len(key) + 1:]
        body = body[body.index("[") + 1: body.index("]")]
        return [float(v) for v in body.replace("\n", " ").split(",") if v.strip()]

    intr = numbers("intrinsics")
    dist = numbers("distortion_coefficients")
    tbs = np.array(numbers("data")).reshape(4, 4)
    res = [int(v) for v in numbers("resolution")]
    k = np.array([[intr[0], 0, intr[2]], [0, intr[1], intr[3]], [0, 0, 1.0]])
    return k, np.array(dist + [0.0]), tbs, tuple(res)


def rectify(root):
    k1, d1, t0, size = sensor(os.path.join(root, "mav0/cam0/sensor.yaml"))
    k2, d2, t1, _ = sensor(os.path.join(root, "mav0/cam1/sensor.yaml"))
    right_from_left = np.linalg.inv(t1) @ t0
    r = right_from_left[:3, :3].copy()
    t = right_from_left[:3, 3].reshape(3, 1).copy()
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        k1, d1, k2, d2, size, r, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
    )
    maps = [
        cv2.initUndistortRectifyMap(k, d, rr, p[:3, :3], size, cv2.CV_32F)
        for k, d, rr, p in ((k1, d1, r1, p1), (k2, d2, r2, p2))
    ]
    return (r1, r2, p1, p2, q), maps


def first_pair(root):
    left = sorted(glob.glob(os.path.join(root, "mav0/cam0/data/*.png")))[0]
    right = os.path.join(root, "mav0/cam1/data", os.path.basename(left))
    return left, right


def main():
    root = sys.argv[1]
    np.set_printoptions(precision=17)
    (r1, r2, p1, p2, q), maps = rectify(root)
    print("OpenCV", cv2.__version__)
    for name, m in (("R1", r1), ("R2", r2), ("P1", p1), ("P2", p2), ("Q", q)):
        print(name, [float(v) for v in m.ravel()])
    samples = [(0, 0), (100, 50), (376, 240), (751, 479), (600, 400), (10, 470)]
    for side, (mx, my) in zip(("left", "right"), maps):
        print(side, "map", [(x, y, float(mx[y, x]), float(my[y, x])) for x, y in samples])
    images = [cv2.imread(p, cv2.IMREAD_UNCHANGED) for p in first_pair(root)]
    print("pair", first_pair(root))
    results = {}
    for side, image, (mx, my) in zip(("left", "right"), images, maps):
        fixed_maps = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        fixed = cv2.remap(image, fixed_maps[0], fixed_maps[1], cv2.INTER_LINEAR)
        floating = cv2.remap(image, mx, my, cv2.INTER_LINEAR)
        results[side] = (fixed, floating)
        # Every 16th pixel from (5, 7): 47 x 30 samples, as hex.
        grid = fixed[7::16, 5::16]
        print(side, "fixed grid", grid.shape, "".join(f"{v:02x}" for v in grid.ravel()))
        grid = floating[7::16, 5::16]
        print(side, "float grid", grid.shape, "".join(f"{v:02x}" for v in grid.ravel()))
    if len(sys.argv) >= 5 and sys.argv[2] == "--compare":
        for side, path in zip(("left", "right"), sys.argv[3:5]):
            ours = cv2.imread(path, cv2.IMREAD_UNCHANGED).astype(np.int64)
            for kind, ref in zip(("fixed-point (CV_16SC2 maps)", "float maps"), results[side]):
                diff = np.abs(ours - ref.astype(np.int64))
                print(
                    f"{side} vs OpenCV {kind}: equal {100 * (diff == 0).mean():.4f} %, "
                    f"within 1 {100 * (diff <= 1).mean():.4f} %, max {diff.max()}"
                )


if __name__ == "__main__" and "--orbslam2" not in sys.argv:
    main()


def orbslam2_left_grid(root):
    """The fixed-point grid of the first left image rectified with ORB-SLAM2's published
    LEFT.K|D|R|P (Examples/Stereo/EuRoC.yaml), as stereo_euroc does."""
    k = np.array([[458.654, 0.0, 367.215], [0.0, 457.296, 248.375], [0.0, 0.0, 1.0]])
    d = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0])
    r = np.array([0.999966347530033, -0.001422739138722922, 0.008079580483432283,
                  0.001365741834644127, 0.9999741760894847, 0.007055629199258132,
                  -0.008089410156878961, -0.007044357138835809, 0.9999424675829176]).reshape(3, 3)
    p = np.array([[435.2046959714599, 0, 367.4517211914062], [0, 435.2046959714599, 252.2008514404297], [0, 0, 1.0]])
    mx, my = cv2.initUndistortRectifyMap(k, d, r, p, (752, 480), cv2.CV_32F)
    image = cv2.imread(first_pair(root)[0], cv2.IMREAD_UNCHANGED)
    fixed_maps = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    grid = cv2.remap(image, fixed_maps[0], fixed_maps[1], cv2.INTER_LINEAR)[7::16, 5::16]
    return "".join(f"{v:02x}" for v in grid.ravel())


if __name__ == "__main__" and "--orbslam2" in sys.argv:
    print("orbslam2 left fixed grid", orbslam2_left_grid(sys.argv[1]))
