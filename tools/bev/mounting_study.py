#!/usr/bin/env python3
"""Which projection suits the model on scans from other mountings than KITTI's car.

For each sensor height, simulates the first lap of a drive (map, every 8th revolution, about 6 m apart) and a
stretch of the second lap (queries, new noise) with `simulate --mount-height H`, and for each
projection preset builds the map and runs `eval` (the paper protocol: a query is answerable with a
map entry within 5 m), printing recall@1 and pose success. The model should be one trained on the
published KITTI images (the authors' checkpoint exported into models/local/).

    tools/bev/mounting_study.py --model models/local/bevplace-paper-fast.onnx \
        [--heights 0.6 1.73] [--presets above-ground kitti-published published-facts]
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools" / "peers"))
from odometry_vs_kiss_icp import binary  # noqa: E402  (the release binary, one place)

LAP1_FRAMES = 583
LAP2_START = 600


def sh(*cmd):
    return subprocess.run([str(c) for c in cmd], check=True, capture_output=True, text=True).stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--sensor", default="VLP-16")
    ap.add_argument("--heights", type=float, nargs="+", default=[0.6, 1.73])
    ap.add_argument("--presets", nargs="+", default=["above-ground", "kitti-published", "published-facts"])
    ap.add_argument("--queries", type=int, default=100, help="revolutions of the second lap")
    ap.add_argument("--step", type=int, default=8, help="map entries: every STEPth revolution of the first lap")
    ap.add_argument("--out", type=Path, default=ROOT / "target" / "mounting-study")
    args = ap.parse_args()
    b = binary()
    rows = []
    for h in args.heights:
        d = args.out / f"{args.sensor}-{h:g}m"
        d.mkdir(parents=True, exist_ok=True)
        lap1, lap2 = d / "lap1.pcap", d / "lap2.pcap"
        if not lap2.exists():
            common = ["--sensor", args.sensor, "--seed", 1, "--mount-height", h]
            sh(b, "simulate", *common, "--frames", LAP1_FRAMES, "-o", lap1, "--poses", d / "lap1_poses.txt")
            sh(b, "simulate", *common, "--start-frame", LAP2_START, "--frames", args.queries, "-o", lap2,
               "--poses", d / "lap2_poses.txt")
        for preset in args.presets:
            m = d / f"{preset}.map"
            if not m.exists():
                sh(b, "map", "build", "--model", args.model, "--pcap", lap1, "--sensor", args.sensor, "--preset", preset,
                   "--poses", d / "lap1_poses.txt", "--step", args.step, "-o", m)
            out = sh(b, "eval", "--model", args.model, "--map", m, "--pcap", lap2, "--sensor", args.sensor,
                     "--preset", preset, "--poses", d / "lap2_poses.txt", "--json")
            r = json.loads(out.strip().splitlines()[-1])
            row = {"sensor": args.sensor, "mount_height_m": h, "preset": preset}
            row.update({k: r[k] for k in ("queries", "answerable", "recall_at_1", "pose_success_rate", "pose_error_median_m") if k in r})
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("| height m | " + " | ".join(args.presets) + " |")
    for h in args.heights:
        cells = [f"{r['recall_at_1']:.3f} / {r.get('pose_success_rate', float('nan')):.3f}"
                 for r in rows if r["mount_height_m"] == h]
        print(f"| {h:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
