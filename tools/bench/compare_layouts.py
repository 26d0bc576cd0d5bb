"""Plain vs fast export, tract and onnxruntime, same images, same thread count, one invocation.

    python3 tools/bench/compare_layouts.py --plain PLAIN.onnx --fast FAST.onnx IMG.png ... [--threads 2] [--runs 3]

tract runs through the compare_models example (build it first: `cargo build --release --example
compare_models`; the two models' runs interleaved, per-image cosine and max abs difference);
onnxruntime's runs of the two models are interleaved too.
Prints a Markdown table of median (and minimum) ms per image.
"""

import argparse
import re
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]


def tract(binary, plain, fast, images, threads, runs):
    cmd = [str(binary), "--threads", str(threads), "--runs", str(runs), str(plain), str(fast)]
    cmd += [str(i) for i in images]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    print(out)
    times = re.findall(r"median ([\d.]+) ms, min ([\d.]+) ms", out)
    return [(float(a), float(b)) for a, b in times]


def onnxruntime(plain, fast, images, threads, runs):
    sessions = []
    for model in (plain, fast):
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        sessions.append(ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"]))
    inputs = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(np.float32)[None, None] for p in images]
    times = [[], []]
    worst = 0.0
    for x in inputs:
        outs = []
        for _ in range(runs):
            outs.clear()
            for k, sess in enumerate(sessions):
                start = time.perf_counter()
                outs.append(sess.run(None, {"bev": x})[0][0])
                times[k].append((time.perf_counter() - start) * 1e3)
        worst = max(worst, float(np.abs(outs[0] - outs[1]).max()))
    print(f"onnxruntime: max abs diff plain vs fast {worst:.2e}")
    return [(float(np.median(t)), float(np.min(t))) for t in times]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plain", required=True)
    ap.add_argument("--fast", required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "examples" / "compare_models"))
    ap.add_argument("images", nargs="+")
    args = ap.parse_args()
    images = [Path(p).resolve() for p in args.images]
    plain, fast = Path(args.plain).resolve(), Path(args.fast).resolve()
    t = tract(args.binary, plain, fast, images, args.threads, args.runs)
    o = onnxruntime(plain, fast, images, args.threads, args.runs)
    print(f"{args.threads} threads, {args.runs} runs x {len(images)} images\n")
    print("| runtime | plain median (min) ms | fast median (min) ms | speed-up (medians) |")
    print("|---|---|---|---|")
    for name, (p, f) in (("tract 0.23", t), (f"onnxruntime {ort.__version__}", o)):
        print(f"| {name} | {p[0]:.1f} ({p[1]:.1f}) | {f[0]:.1f} ({f[1]:.1f}) | {p[0] / f[0]:.2f}x |")


if __name__ == "__main__":
    main()
