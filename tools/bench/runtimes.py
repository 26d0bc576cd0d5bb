"""Median per-image inference time of one ONNX model in tract (our binary's `bench`) and in
onnxruntime, same images, same thread count, one invocation; prints a Markdown table.

    python3 tools/bench/runtimes.py --model models/bevplace-ref.onnx [--threads 2] [--runs 20]
"""

import argparse
import json
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
SCENES = [ROOT / "models" / "fixtures" / "bevplace-ref" / f"{n}.png" for n in ("scene_a", "scene_b", "scene_c")]


def tract(binary, model, images, threads, runs):
    cmd = [str(binary), "bench", "--model", str(model), "--threads", str(threads), "--runs", str(runs), "--json"]
    for image in images:
        cmd += ["--image", str(image)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    report = json.loads(out.strip().splitlines()[-1])
    return report["inference_ms_median"], report["inference_ms_p99"]


def onnxruntime(model, images, threads, runs):
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    inputs = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE).astype(np.float32)[None, None] for p in images]
    sess.run(None, {"bev": inputs[0]})
    times = []
    for i in range(runs):
        start = time.perf_counter()
        sess.run(None, {"bev": inputs[i % len(inputs)]})
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times)), float(np.percentile(times, 99))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "bevplace-edge"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--image", action="append", help="BEV PNG (repeatable; default: the shipped scenes)")
    args = ap.parse_args()
    images = [Path(p) for p in args.image] if args.image else SCENES
    t_med, t_p99 = tract(args.binary, args.model, images, args.threads, args.runs)
    o_med, o_p99 = onnxruntime(args.model, images, args.threads, args.runs)
    print(f"model {args.model}, {args.threads} threads, {args.runs} runs, {len(images)} images\n")
    print("| runtime | median ms | p99 ms | median vs onnxruntime |")
    print("|---|---|---|---|")
    print(f"| tract 0.23 (bevplace-edge bench) | {t_med:.1f} | {t_p99:.1f} | {t_med / o_med:.2f}x |")
    print(f"| onnxruntime {ort.__version__} | {o_med:.1f} | {o_p99:.1f} | 1.00x |")


if __name__ == "__main__":
    main()
