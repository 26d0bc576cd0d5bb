#!/usr/bin/env python3
"""GPS_INPUT of `run` decoded by pymavlink, against the simulator's truth on the earth.

Opens a pseudo-terminal, runs the command after `--` with `{pty}` replaced by its name (give `run` a MAVLink
output on it, `--set outputs.mavlink={device="{pty}", ...}`, and `--fix-log FILE`), collects every byte `run`
wrote there and decodes them with pymavlink. Each GPS_INPUT is joined to the fix of its time (`time_usec` is the
fix's `time_unix_us`), so to its scan, whose truth line (`--truth`, the capture's `simulate --poses`) is placed on
the earth as tools/map/gnss_from_truth.py placed it (`--origin`, `--heading-deg`). Prints (JSON) the messages,
pymavlink's receive errors, the fix types, and the horizontal error of the decoded latitude and longitude.

    tools/map/gps_input_check.py --fix-log F --truth lap2_poses.txt --origin 47.3977,8.5456,535 --heading-deg 30 \\
        -- bevplace-edge run ... --set 'outputs.mavlink={device="{pty}", messages=["gps_input"]}' --fix-log F
"""

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import tty

sys.path.insert(0, os.path.dirname(__file__))
from ate import read as read_kitti  # noqa: E402
from geodesy import Plane, parse_origin, truth_enu  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fix-log", required=True)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--origin", required=True, help="LAT,LON,HEIGHT of the truth's first scan")
    ap.add_argument("--heading-deg", type=float, default=0.0)
    ap.add_argument("--first", type=int, default=0, help="the truth line of the capture's first scan")
    ap.add_argument("--bytes-out", help="keep the MAVLink bytes here")
    ap.add_argument("--command-out", help="the command's standard output goes here (default: standard error)")
    ap.add_argument("command", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        sys.exit("no command after --")

    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    chunks = []

    def read():
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    out = open(args.command_out, "w") if args.command_out else sys.stderr
    rc = subprocess.call([c.replace("{pty}", name) for c in command], stdout=out)
    os.close(slave)
    reader.join(timeout=5.0)
    data = b"".join(chunks)
    if args.bytes_out:
        with open(args.bytes_out, "wb") as f:
            f.write(data)

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    messages = [m for m in mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    gps = [m for m in messages if m.get_type() == "GPS_INPUT"]
    scans = {}
    with open(args.fix_log) as f:
        for line in f:
            fix = json.loads(line)
            scans[fix["time_unix_us"]] = fix["scan"]
    lat0, lon0, h0 = parse_origin(args.origin)
    plane = Plane(lat0, lon0, h0)
    truth = read_kitti(args.truth)
    errors, fix_types, unjoined = [], {}, 0
    for m in gps:
        fix_types[m.fix_type] = fix_types.get(m.fix_type, 0) + 1
        scan = scans.get(m.time_usec)
        if m.fix_type < 3:
            continue
        if scan is None or args.first + scan >= len(truth):
            unjoined += 1
            continue
        e, n, _ = plane.to_local(m.lat * 1e-7, m.lon * 1e-7, h0)
        te, tn = truth_enu(truth[args.first + scan], args.heading_deg)
        errors.append(math.hypot(e - te, n - tn))
    errors.sort()
    pick = lambda q: errors[min(len(errors) - 1, int(q * len(errors)))] if errors else None  # noqa: E731
    first = next((m for m in gps if m.fix_type >= 3), None)
    print(
        json.dumps(
            {
                "run_exit": rc,
                "bytes": len(data),
                "messages": len(messages),
                "receive_errors": mav.total_receive_errors,
                "gps_input": len(gps),
                "fix_types": fix_types,
                "with_position": len(errors),
                "not_joined_to_a_scan": unjoined,
                "error_median_m": pick(0.5),
                "error_p90_m": pick(0.9),
                "error_max_m": errors[-1] if errors else None,
                "first_fix": first and {"lat_deg": first.lat * 1e-7, "lon_deg": first.lon * 1e-7, "alt_m": first.alt},
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
