#!/usr/bin/env python3
"""NMEA GGA + GST lines from the simulator's truth poses, as a GNSS receiver on the sensor would give them.

The truth (`simulate --poses`, KITTI layout) is in the first scan's frame; `--heading-deg` says where that frame's
x axis points (degrees clockwise from north) and `--origin` where the first scan is (WGS84 latitude, longitude,
height above the ellipsoid). Line k of the truth is the middle of revolution `--first-frame` + k, at
`--start-unix` + (`--first-frame` + k + 0.5) * `--period` seconds: `simulate`'s defaults (its drive starts at Unix
1704070770 s, 10 revolutions a second); the scans of its capture have the same clock (pcap record times).

Samples at `--rate` Hz on whole multiples of the period (UTC), the truth interpolated linearly between its lines.
Each sample's error is a bias plus Gaussian noise of `--noise` m on each of east and north (independent per
sample). The bias is `--bias` m long, towards `--bias-bearing-deg` (clockwise from north), the same for every
sample; with `--bias-walk-s T` it varies instead: a first-order Gauss-Markov process on each of east and north
with time constant T s and a stationary deviation of `--bias` / sqrt(2) m on each (so `--bias` m rms in all),
started from that distribution. `--outliers N` moves N samples (chosen at random) 30 to 100 m in a random
direction (bad GNSS samples; drawn apart, so the other samples are the same as without them). Everything
random comes from `--seed`. GST states `--noise` as the latitude and
longitude sigmas (the bias is not in them, as a receiver does not know its own). `--csv` writes the same samples
as `time_s,lat_deg,lon_deg,sigma_m` rows, the time in Unix seconds (the capture's clock).

    tools/map/gnss_from_truth.py --truth sim_poses.txt --origin 47.3977,8.5456,535 --heading-deg 30 -o gnss.nmea
"""

import argparse
import math
import random
import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from ate import read as read_kitti  # noqa: E402
from geodesy import Plane, parse_origin, truth_enu  # noqa: E402


def checksum(body):
    c = 0
    for b in body.encode():
        c ^= b
    return c


def sentence(body):
    return f"${body}*{checksum(body):02X}\r\n"


def time_of_day(centiseconds):
    """`hhmmss.ss` of a Unix time in centiseconds (UTC)."""
    cs = centiseconds % 8_640_000
    return f"{cs // 360_000:02d}{cs // 6000 % 60:02d}{cs // 100 % 60:02d}.{cs % 100:02d}"


def dm(deg, width):
    a = abs(deg)
    total = round(a * 60.0 * 1e6) / 1e6
    d = math.floor(total / 60.0)
    return f"{d:0{width}d}{total - d * 60.0:09.6f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--origin", required=True, help="LAT,LON,HEIGHT of the first scan")
    ap.add_argument("--heading-deg", type=float, default=0.0)
    ap.add_argument("--start-unix", type=float, default=1704070770.0)
    ap.add_argument("--first-frame", type=int, default=0)
    ap.add_argument("--period", type=float, default=0.1)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--noise", type=float, default=2.0)
    ap.add_argument("--bias", type=float, default=0.5)
    ap.add_argument("--bias-bearing-deg", type=float, default=45.0)
    ap.add_argument("--bias-walk-s", type=float)
    ap.add_argument("--outliers", type=int, default=0)
    ap.add_argument("--geoid-separation", type=float, default=47.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--csv", action="store_true", help="write time_s,lat_deg,lon_deg,sigma_m (Unix seconds) instead")
    ap.add_argument("-o", "--output", required=True)
    args = ap.parse_args()

    lat0, lon0, h0 = parse_origin(args.origin)
    plane = Plane(lat0, lon0, h0)
    truth = [truth_enu(p, args.heading_deg) for p in read_kitti(args.truth)]
    times = [args.start_unix + (args.first_frame + k + 0.5) * args.period for k in range(len(truth))]
    rng = random.Random(args.seed)
    # Whole ticks of 1 / rate seconds within the truth's span.
    first_tick = math.ceil(times[0] * args.rate - 1e-9)
    last_tick = math.floor(times[-1] * args.rate + 1e-9)
    ticks = list(range(first_tick, last_tick + 1))
    # The outliers from their own stream: the other samples are the same with or without them.
    outlier_rng = random.Random(args.seed + 1_000_003)
    bad = set(outlier_rng.sample(range(len(ticks)), min(args.outliers, len(ticks))))
    bearing = math.radians(args.bias_bearing_deg)
    bias = [args.bias * math.sin(bearing), args.bias * math.cos(bearing)]
    if args.bias_walk_s:
        axis = args.bias / math.sqrt(2.0)
        bias = [rng.gauss(0.0, axis), rng.gauss(0.0, axis)]
    lines = ["time_s,lat_deg,lon_deg,sigma_m\n"] if args.csv else []
    k = 0
    previous = None
    for i, tick in enumerate(ticks):
        t = tick / args.rate
        while k + 2 < len(times) and times[k + 1] < t:
            k += 1
        f = (t - times[k]) / (times[k + 1] - times[k])
        e = truth[k][0] + f * (truth[k + 1][0] - truth[k][0])
        n = truth[k][1] + f * (truth[k + 1][1] - truth[k][1])
        if args.bias_walk_s and previous is not None:
            decay = math.exp(-(t - previous) / args.bias_walk_s)
            spread = args.bias / math.sqrt(2.0) * math.sqrt(1.0 - decay * decay)
            bias = [b * decay + rng.gauss(0.0, spread) for b in bias]
        previous = t
        e += bias[0] + rng.gauss(0.0, args.noise)
        n += bias[1] + rng.gauss(0.0, args.noise)
        if i in bad:
            r, a = outlier_rng.uniform(30.0, 100.0), outlier_rng.uniform(0.0, 2.0 * math.pi)
            e, n = e + r * math.cos(a), n + r * math.sin(a)
        lat, lon, h = plane.to_geodetic(e, n)
        if args.csv:
            lines.append(f"{tick / args.rate:.3f},{lat:.9f},{lon:.9f},{args.noise:.3f}\n")
            continue
        hhmmss = time_of_day(round(tick * 100 / args.rate))
        ns, ew = ("N" if lat >= 0 else "S"), ("E" if lon >= 0 else "W")
        msl = h - args.geoid_separation
        lines.append(
            sentence(
                f"GPGGA,{hhmmss},{dm(lat, 2)},{ns},{dm(lon, 3)},{ew},1,12,1.0,{msl:.2f},M,{args.geoid_separation:.2f},M,,"
            )
        )
        s = args.noise
        lines.append(sentence(f"GPGST,{hhmmss},{s:.2f},{s:.2f},{s:.2f},0.0,{s:.2f},{s:.2f},{s:.2f}"))
    with open(args.output, "w", newline="") as out:
        out.writelines(lines)
    print(
        f"wrote {args.output}: {len(ticks)} {'CSV rows' if args.csv else 'GGA + GST'} at {args.rate:g} Hz, noise {args.noise} m per axis, "
        f"bias {'walk ' + str(args.bias_walk_s) + ' s' if args.bias_walk_s else 'constant'} "
        f"({args.bias} m), {len(bad)} outliers, seed {args.seed}"
    )


if __name__ == "__main__":
    main()
