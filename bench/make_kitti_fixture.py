#!/usr/bin/env python3
"""Writes tests/data/kitti_fixture/ (a 3-frame KITTI odometry sequence `05` with tiny 16x8
8-bit grey PNGs, times.txt, calib.txt with KITTI 04-12's P0/P1, and poses/05.txt).
Standard library only. Usage: python3 bench/make_kitti_fixture.py"""
import os
import struct
import zlib

ROOT = os.path.join(os.path.dirname(__file__), "..", "tests", "data", "kitti_fixture")


def png_grey(path, width, height, value_of):
    raw = b"".join(b"\x00" + bytes(value_of(x, y) for x in range(width)) for y in range(height))

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9))
                + chunk(b"IEND", b""))


seq = os.path.join(ROOT, "sequences", "05")
for camera in ("image_0", "image_1"):
    os.makedirs(os.path.join(seq, camera), exist_ok=True)
for i in range(3):
    for c, camera in enumerate(("image_0", "image_1")):
        png_grey(os.path.join(seq, camera, "%06d.png" % i), 16, 8,
                 lambda x, y, i=i, c=c: (x * 16 + y * 8 + i * 10 + c * 3) % 256)
with open(os.path.join(seq, "times.txt"), "w") as f:
    f.write("0.000000e+00\n1.036612e-01\n2.073224e-01\n")
with open(os.path.join(seq, "calib.txt"), "w") as f:
    f.write("P0: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 0.000000000000e+00 "
            "0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 "
            "0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n")
    f.write("P1: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 -3.798145000000e+02 "
            "0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 "
            "0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00\n")
    f.write("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
os.makedirs(os.path.join(ROOT, "poses"), exist_ok=True)
with open(os.path.join(ROOT, "poses", "05.txt"), "w") as f:
    for i in range(3):
        f.write("1 0 0 0 0 1 0 0 0 0 1 %.1f\n" % (0.5 * i))
