#!/usr/bin/env python3
"""A GNSS-anchored build (`map build --gnss`) against the simulator's truth on the earth, without any alignment.

The build's poses (`--write-poses`) are east-north on the tangent plane at the map's origin (the `gnss` part of
`--graph-report`); the truth is placed on the earth as tools/map/gnss_from_truth.py placed it (`--origin`,
`--heading-deg`). Each pose goes to WGS84 through the map's origin and back onto the truth's plane, where it is
compared with its truth line (`--first N`: the build's first frame). Prints (JSON) the ATE in metres east/north
(RMSE, median, max), the mean error east and north (a constant GNSS bias shows there), the ATE after a rigid
alignment beside it (the map's shape alone), and how far the map's origin is from the truth's first scan of the
build.

    tools/map/gnss_ate.py --truth sim_poses.txt --origin 47.3977,8.5456,535 --heading-deg 30 \\
                          --poses built-poses.txt --report report.json [--first N]
"""

import argparse
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
from ate import ate, read as read_kitti  # noqa: E402
from geodesy import Plane, parse_origin, truth_enu  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--origin", required=True, help="LAT,LON,HEIGHT of the truth's first scan")
    ap.add_argument("--heading-deg", type=float, default=0.0)
    ap.add_argument("--poses", required=True)
    ap.add_argument("--report", required=True)
    ap.add_argument("--first", type=int, default=0)
    args = ap.parse_args()

    lat0, lon0, h0 = parse_origin(args.origin)
    truth_plane = Plane(lat0, lon0, h0)
    with open(args.report) as f:
        g = json.load(f).get("gnss")
    if not g:
        sys.exit(f"{args.report}: no gnss part (a build without --gnss)")
    map_plane = Plane(g["origin_lat_deg"], g["origin_lon_deg"], g["origin_alt_m"])
    built = read_kitti(args.poses)
    truth = [truth_enu(p, args.heading_deg) for p in read_kitti(args.truth)[args.first : args.first + len(built)]]
    if len(truth) != len(built):
        sys.exit(f"{len(built)} poses but {len(truth)} truth lines from {args.first}")
    on_truth = []
    for p in built:
        lat, lon, h = map_plane.to_geodetic(p[0], p[1])
        e, n, _ = truth_plane.to_local(lat, lon, h)
        on_truth.append((e, n))
    errors = [(b[0] - t[0], b[1] - t[1]) for b, t in zip(on_truth, truth)]
    distances = sorted(math.hypot(*e) for e in errors)
    origin = truth_plane.to_local(g["origin_lat_deg"], g["origin_lon_deg"], g["origin_alt_m"])
    aligned = ate([(p[0], p[1]) for p in on_truth], truth)
    out = {
        "frames": len(built),
        "ate_rmse_m": math.sqrt(sum(d * d for d in distances) / len(distances)),
        "ate_median_m": distances[len(distances) // 2],
        "ate_max_m": distances[-1],
        "mean_error_east_m": sum(e[0] for e in errors) / len(errors),
        "mean_error_north_m": sum(e[1] for e in errors) / len(errors),
        "ate_rmse_after_rigid_alignment_m": aligned[0],
        "origin_error_m": math.hypot(origin[0] - truth[0][0], origin[1] - truth[0][1]),
        "origin_error_en_m": [origin[0] - truth[0][0], origin[1] - truth[0][1]],
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
