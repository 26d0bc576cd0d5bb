"""Peak resident set of `bevplace-edge run` on the shipped capture, for several builds and maps in one
invocation: each round runs every build with every map (builds alternate, so a slow phase of the
machine hits all of them), `/usr/bin/time -v` reads the peak; prints the median per cell and the rounds.

    python3 tools/bench/rss_table.py --build NAME=BINARY... (--model M --map NAME=MAP... | --case NAME=MODEL,MAP...) \
        [--config config/replay-demo.toml] [--rounds 3] [--json]

The columns are the maps (all with --model) or the cases (each its own model and map). A map and its
model must belong together (a map records its model's sha256; `run` refuses others).
"""

import argparse
import json
import re
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PEAK = re.compile(r"Maximum resident set size \(kbytes\): (\d+)")


def named(text):
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path).resolve()


def case(text):
    name, sep, paths = text.partition("=")
    model, comma, map_path = paths.partition(",")
    if not sep or not name or not comma or not model or not map_path:
        raise argparse.ArgumentTypeError(f"expected NAME=MODEL,MAP, got {text!r}")
    return name, (Path(model).resolve(), Path(map_path).resolve())


def peak_rss_kb(binary, config, model, map_path):
    """One `run` to the end of the capture; its peak resident set in kB."""
    cmd = ["/usr/bin/time", "-v", str(binary), "run", "--config", str(config)]
    # --set takes TOML values; a JSON string is a TOML basic string (quotes and backslashes escaped).
    cmd += ["--set", f"model.path={json.dumps(str(model))}", "--set", f"map.path={json.dumps(str(map_path))}"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    found = PEAK.search(done.stderr)
    if not found:
        sys.exit(f"no peak resident set in the output of {' '.join(cmd)}")
    return int(found.group(1))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, help="the model of every --map")
    ap.add_argument("--build", required=True, action="append", type=named, help="NAME=BINARY")
    ap.add_argument("--map", action="append", default=[], type=named, help="NAME=MAP (with --model)")
    ap.add_argument("--case", action="append", default=[], type=case, help="NAME=MODEL,MAP")
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "replay-demo.toml")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if bool(args.map) == bool(args.case) or bool(args.map) != bool(args.model):
        ap.error("give either --model with --map, or --case")
    config = args.config.resolve()
    columns = [(name, (args.model.resolve(), path)) for name, path in args.map] + args.case

    peaks = {(b, c): [] for b, _ in args.build for c, _ in columns}
    for _ in range(args.rounds):
        for column, (model, map_path) in columns:
            for build_name, binary in args.build:
                peaks[build_name, column].append(peak_rss_kb(binary, config, model, map_path))

    if args.json:
        for (b, m), values in peaks.items():
            print(json.dumps({"build": b, "map": m, "peak_rss_kb_median": statistics.median(values), "rounds": values}))
        return
    print("| build | " + " | ".join(c for c, _ in columns) + " |")
    print("|---|" + "---|" * len(columns))
    for b, _ in args.build:
        cells = []
        for m, _ in columns:
            values = peaks[b, m]
            median = statistics.median(values)
            rounds = " / ".join(f"{v:,}" for v in values)
            cells.append(f"{median:,.0f} kB = {median / 1024:.1f} MiB ({rounds})")
        print(f"| {b} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
