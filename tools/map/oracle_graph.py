#!/usr/bin/env python3
"""Where a self-built map's error comes from: its graph with one kind of edge replaced by the truth's.

Reads the graph `map build --write-g2o` wrote and the drive's truth (KITTI layout), and writes the
same graph (same start poses, same information matrices) with one change:

- `odometry`: every odometry edge (consecutive nodes) measures the truth's relative pose;
- `loops`: every loop edge measures the truth's relative pose of its two frames; with
  `--drop-wrong`, loops more than 2 m or 5 degrees from it are left out instead;
- `true-loops`: the graph's loops are replaced by truth loops: every `--every`-th frame (older
  than the window) with its nearest frame at least `--window` frames older within `--radius-m`
  on the truth, information `--loop-sigma M,RAD`.

Solve the result with tools/bench/solver_compare and score it with tools/map/ate.py. A diagnostic
that reads the truth: it says how low the ATE could go with perfect odometry or perfect loops, for
docs/map.md; it is not part of any build.

    tools/map/oracle_graph.py --graph 00.g2o --truth pose.txt --mode loops -o oracle.g2o
"""

import argparse
import math
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from ate import read  # noqa: E402


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def relative(a, b):
    """Pose of b in a's frame (x, y, yaw)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2]))


def edge_line(i, j, z, info):
    return "EDGE_SE2 %d %d %.17g %.17g %.17g %s\n" % (i, j, z[0], z[1], z[2], " ".join("%.17g" % v for v in info))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--graph", required=True)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--first", type=int, default=0, help="truth line of the graph's node 0")
    ap.add_argument("--mode", choices=["odometry", "loops", "true-loops"], required=True)
    ap.add_argument("--drop-wrong", action="store_true")
    ap.add_argument("--radius-m", type=float, default=5.0)
    ap.add_argument("--window", type=int, default=300)
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--loop-sigma", default="0.08,0.005")
    ap.add_argument("-o", "--output", required=True)
    a = ap.parse_args()

    vertices, edges = [], []
    with open(a.graph) as f:
        for line in f:
            p = line.split()
            if not p:
                continue
            if p[0] == "VERTEX_SE2":
                vertices.append(line)
            elif p[0] == "EDGE_SE2":
                edges.append((int(p[1]), int(p[2]), [float(x) for x in p[3:6]], [float(x) for x in p[6:12]]))
    truth = read(a.truth)[a.first : a.first + len(vertices)]
    if len(truth) < len(vertices):
        sys.exit(f"{a.truth}: {len(truth)} poses from line {a.first}, the graph has {len(vertices)} nodes")

    out, kept, dropped = [], 0, 0
    for i, j, z, info in edges:
        odometry = j == i + 1
        t = relative(truth[i], truth[j])
        if odometry:
            out.append(edge_line(i, j, t if a.mode == "odometry" else z, info))
        elif a.mode == "loops":
            wrong = math.hypot(z[0] - t[0], z[1] - t[1]) > 2.0 or abs(wrap(z[2] - t[2])) > math.radians(5)
            if wrong and a.drop_wrong:
                dropped += 1
                continue
            out.append(edge_line(i, j, t, info))
            kept += 1
        elif a.mode == "odometry":
            out.append(edge_line(i, j, z, info))
            kept += 1
    if a.mode == "true-loops":
        sm, sr = (float(x) for x in a.loop_sigma.split(","))
        info = [1 / sm**2, 0, 0, 1 / sm**2, 0, 1 / sr**2]
        for j in range(a.window + 1, len(truth), a.every):
            best = min(range(j - a.window), key=lambda i: math.dist(truth[i][:2], truth[j][:2]))
            if math.dist(truth[best][:2], truth[j][:2]) <= a.radius_m:
                out.append(edge_line(best, j, relative(truth[best], truth[j]), info))
                kept += 1
    with open(a.output, "w") as f:
        f.writelines(vertices)
        f.writelines(out)
    print(f"mode {a.mode} nodes {len(vertices)} loops {kept} dropped {dropped}")


if __name__ == "__main__":
    main()
