#!/usr/bin/env python3
"""Writes a DBoW2 text vocabulary with ORBvoc.txt's shape (k = 10, L = 6: 10^6 words,
1 111 110 nodes, random descriptors and weights) for measuring how fast `slamopt` loads a
vocabulary of that size (ORBvoc.txt itself is not reachable here).

    python3 bench/dbow2_synthetic_orbvoc.py /tmp/orbvoc-shape.txt
    /usr/bin/time -v ./target/release/slamopt vocab info /tmp/orbvoc-shape.txt
"""
import random
import sys


def main() -> None:
    out = sys.argv[1]
    k, levels = 10, 6
    rng = random.Random(0)
    with open(out, "w") as f:
        f.write(f"{k} {levels}  0 0")
        # Nodes in breadth-first id order, as DBoW2 numbers them (root 0 implicit).
        level_start, level_count, next_id = 0, 1, 1
        for depth in range(levels):
            for parent in range(level_start, level_start + level_count):
                for _ in range(k):
                    leaf = depth == levels - 1
                    desc = " ".join(str(rng.randrange(256)) for _ in range(32))
                    weight = f"{rng.uniform(0.5, 12.0):.6f}" if leaf else "0"
                    f.write(f"\n{parent} {int(leaf)} {desc} {weight}")
                    next_id += 1
            level_start += level_count
            level_count *= k
    print(f"wrote {out}: {next_id - 1} nodes")


if __name__ == "__main__":
    main()
