#!/usr/bin/env python3
"""Expected numbers for tests/dataset_real.rs: TUM associate.py's logic (greedy over all
(rgb, depth) pairs with |dt| < 0.02 s sorted by |dt|, each stamp used once), re-implemented
here in a few lines. Usage: python3 bench/tum_associate_reference.py DATA/tum/rgbd_dataset_freiburg1_rpy [OFFSET]
(OFFSET is associate.py's --offset, added to the depth stamps; default 0). The checksum is
sum(1000 * rank of the rgb stamp + rank of the depth stamp) over the matches, ranks in sorted order."""
import sys


def read_file_list(path):
    entries = {}
    for line in open(path):
        line = line.replace(",", " ").replace("\t", " ")
        if len(line) > 0 and line[0] != "#":
            fields = [v.strip() for v in line.split(" ") if v.strip() != ""]
            if len(fields) > 1:
                entries[float(fields[0])] = fields[1:]
    return entries


def associate(first, second, offset=0.0, max_difference=0.02):
    first_keys = list(first.keys())
    second_keys = list(second.keys())
    potential = [(abs(a - (b + offset)), a, b) for a in first_keys for b in second_keys
                 if abs(a - (b + offset)) < max_difference]
    potential.sort()
    matches = []
    for _, a, b in potential:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


root = sys.argv[1]
rgb = read_file_list(root + "/rgb.txt")
depth = read_file_list(root + "/depth.txt")
offset = float(sys.argv[2]) if len(sys.argv) > 2 else 0.0
matches = associate(rgb, depth, offset)
print("rgb", len(rgb), "depth", len(depth), "pairs", len(matches))
print("first pair %.6f %.6f" % matches[0], "last pair %.6f %.6f" % matches[-1])
print("first rgb %.6f last rgb %.6f" % (min(rgb), max(rgb)))
print("max |dt| %.6f" % max(abs(a - (b + offset)) for a, b in matches))
rgb_rank = {t: i for i, t in enumerate(sorted(rgb))}
depth_rank = {t: i for i, t in enumerate(sorted(depth))}
print("checksum", sum(1000 * rgb_rank[a] + depth_rank[b] for a, b in matches))
