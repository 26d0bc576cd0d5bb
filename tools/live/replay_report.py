"""Summarise a replay of `bevplace-edge run` against the simulator's ground truth.

Usage: replay_report.py FIX_LOG.jsonl POSES.txt RUN_SUMMARY.json [--scans-per-loop N]

FIX_LOG is what `run --fix-log` wrote, POSES the KITTI-layout ground truth of the capture's
revolutions (scan k of a looped replay is revolution k mod N), RUN_SUMMARY the object `run --json`
printed. Prints one JSON object: fixes per second, position errors (median, p90, max), latency to the
last output (median, p99, first/last third), drops. Standard library only.
"""

import json
import math
import sys


def quantile(values, q):
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, round(q * (len(v) - 1)))]


def main():
    args = sys.argv[1:]
    per_loop = None
    if "--scans-per-loop" in args:
        i = args.index("--scans-per-loop")
        per_loop = int(args[i + 1])
        del args[i:i + 2]
    fix_log, poses_path, summary_path = args
    truth = []
    with open(poses_path) as f:
        for line in f:
            v = [float(x) for x in line.split()]
            if len(v) == 12:
                truth.append((v[3], v[7]))
    per_loop = per_loop or len(truth)
    summary = json.load(open(summary_path))
    errors, no_fix = [], {}
    with open(fix_log) as f:
        for line in f:
            rec = json.loads(line)
            fix = rec["fix"]
            if "Ok" not in fix:
                reason = next(iter(fix["Err"])) if isinstance(fix["Err"], dict) else fix["Err"]
                no_fix[reason] = no_fix.get(reason, 0) + 1
                continue
            x, y = fix["Ok"]["position"]
            tx, ty = truth[rec["scan"] % per_loop]
            errors.append(math.hypot(x - tx, y - ty))
    fixes = len(errors)
    out = {
        "scans": summary["scans"],
        "fixes": fixes,
        "no_fixes": no_fix,
        "duration_s": summary["duration_s"],
        "fixes_per_s": fixes / summary["duration_s"],
        "error_median_m": quantile(errors, 0.5),
        "error_p90_m": quantile(errors, 0.9),
        "error_max_m": max(errors) if errors else float("nan"),
        "latency_ms_median": summary["latency_ms_median"],
        "latency_ms_p99": summary["latency_ms_p99"],
        "latency_ms_median_thirds": summary["latency_ms_median_thirds"],
        "dropped": summary["dropped"],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
