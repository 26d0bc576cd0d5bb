#!/usr/bin/env python3
"""ATE of a trajectory against the truth after a rigid SE(2) alignment, and wrong loops.

Both files are in the KITTI layout (12 numbers a line, the planar pose from columns 3 and 7 and the
heading from the rotation's first column, as bevplace-edge reads them). `--first N` says which
truth line the estimate's first line is (a build over `--frames N..M`). The alignment is the
least-squares rotation and translation of the estimate's positions onto the truth's (2D Kabsch, no
scale). With `--report` (the `--graph-report` JSON of `map build` without poses) each loop of the
graph is scored: wrong when its registered relative pose is more than 2 m or 5 degrees from the
truth's; the loops the robust loss kept (weight >= 0.5) and all of them are counted apart.

    tools/map/ate.py --truth pose.txt --poses built.txt [--odometry odom.txt] [--report r.json] [--first N] [--json]
                     [--truth-in-map OUT]

`--drive-starts 0,N,...` (a build from several `--pcap` drives, their first lines): also the RMSE
of each drive's lines under the one alignment of all of them.

`--truth-in-map OUT` writes every line of the truth carried into the built poses' frame by the
inverse of the alignment (z 0): the poses `eval` scores queries with against a map built without
poses.
"""

import argparse
import json
import math
import sys


def read(path):
    poses = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            v = [float(x) for x in line.split()]
            if len(v) != 12:
                sys.exit(f"{path}:{n}: {len(v)} values, expected 12")
            poses.append((v[3], v[7], math.atan2(v[4], v[0])))
    return poses


def align(est, truth):
    """Rotation angle and translation taking est positions onto truth positions (least squares)."""
    n = len(est)
    mx = sum(p[0] for p in est) / n
    my = sum(p[1] for p in est) / n
    tx = sum(p[0] for p in truth) / n
    ty = sum(p[1] for p in truth) / n
    sxx = sum((e[0] - mx) * (t[0] - tx) + (e[1] - my) * (t[1] - ty) for e, t in zip(est, truth))
    sxy = sum((e[0] - mx) * (t[1] - ty) - (e[1] - my) * (t[0] - tx) for e, t in zip(est, truth))
    a = math.atan2(sxy, sxx)
    c, s = math.cos(a), math.sin(a)
    return a, (tx - (c * mx - s * my), ty - (s * mx + c * my))


def squared_errors(est, truth):
    a, (dx, dy) = align(est, truth)
    c, s = math.cos(a), math.sin(a)
    return [(c * e[0] - s * e[1] + dx - t[0]) ** 2 + (s * e[0] + c * e[1] + dy - t[1]) ** 2 for e, t in zip(est, truth)]


def ate(est, truth):
    sq = squared_errors(est, truth)
    errors = sorted(math.sqrt(v) for v in sq)
    return math.sqrt(sum(sq) / len(sq)), errors[len(errors) // 2], errors[-1]


def relative(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, wrap(b[2] - a[2]))


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--poses", required=True)
    ap.add_argument("--odometry")
    ap.add_argument("--report")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--truth-in-map")
    ap.add_argument("--drive-starts", type=lambda s: [int(x) for x in s.split(",")])
    args = ap.parse_args()
    truth_all = read(args.truth)
    out = {}
    for key, path in [("optimised", args.poses), ("odometry", args.odometry)]:
        if not path:
            continue
        est = read(path)
        truth = truth_all[args.first:args.first + len(est)]
        if len(truth) != len(est):
            sys.exit(f"{path}: {len(est)} poses, the truth has {len(truth)} from line {args.first}")
        rmse, median, worst = ate(est, truth)
        out[key] = {"frames": len(est), "ate_rmse_m": rmse, "ate_median_m": median, "ate_max_m": worst}
        if args.drive_starts:
            sq = squared_errors(est, truth)
            ends = args.drive_starts[1:] + [len(est)]
            for d, (a, b) in enumerate(zip(args.drive_starts, ends)):
                out[key][f"drive{d + 1}_rmse_m"] = math.sqrt(sum(sq[a:b]) / max(b - a, 1))
    if args.truth_in_map:
        est = read(args.poses)
        a, (dx, dy) = align(est, truth_all[args.first:args.first + len(est)])
        c, s = math.cos(-a), math.sin(-a)
        with open(args.truth_in_map, "w") as f:
            for x, y, yaw in truth_all:
                mx, my = c * (x - dx) - s * (y - dy), s * (x - dx) + c * (y - dy)
                cy, sy = math.cos(yaw - a), math.sin(yaw - a)
                f.write(f"{cy:.9e} {-sy:.9e} 0 {mx:.6f} {sy:.9e} {cy:.9e} 0 {my:.6f} 0 0 1 0\n")
    if args.report:
        with open(args.report) as f:
            report = json.load(f)
        wrong_kept, wrong_all, worst = 0, 0, []
        for l in report["loops"]:
            t = relative(truth_all[args.first + l["from"]], truth_all[args.first + l["to"]])
            m = (l["x"], l["y"], math.radians(l["yaw_deg"]))
            # The measured pose's error, in the older frame's axes.
            dt = math.hypot(t[0] - m[0], t[1] - m[1])
            dyaw = abs(math.degrees(wrap(t[2] - m[2])))
            wrong = dt > 2.0 or dyaw > 5.0
            wrong_all += wrong
            wrong_kept += wrong and l["weight"] >= 0.5
            worst.append((dt, dyaw))
        out["loops"] = {
            "in_graph": len(report["loops"]),
            "wrong_in_graph": wrong_all,
            "wrong_kept_by_the_loss": wrong_kept,
            "translation_error_max_m": max((w[0] for w in worst), default=0.0),
            "yaw_error_max_deg": max((w[1] for w in worst), default=0.0),
        }
    if args.json:
        print(json.dumps(out))
    else:
        for key, v in out.items():
            print(key, " ".join(f"{k} {x:.4f}" if isinstance(x, float) else f"{k} {x}" for k, x in v.items()))


if __name__ == "__main__":
    main()
