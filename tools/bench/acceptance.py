"""The speed table of one invocation: median per-image inference of the fast and the plain export in
tract (our binary's `bench`), of onnxruntime on both, and of the authors' steps in PyTorch
(tools/export/reference.py with their layers), all on the same images and thread count; then the
end-to-end scan path (`bench --capture`: decode .. encode) with each layout of a model of the same
architecture. Rounds alternate the runtimes, so slow phases of a noisy machine hit all of them.

    python3 tools/bench/acceptance.py --plain P.onnx --fast F.onnx [--split S/] --image IMG... \
        [--checkpoint C] [--e2e-plain M.onnx:CONFIG] [--e2e-fast M.onnx:CONFIG] [--threads 2]

--split adds the split model's folder (export.py --split) in tract; --tract-kernels-too times each
tract row a second time with tract's own kernels only (`bench --tract-kernels`, no project kernels:
docs/model.md "Project kernels"). Prints a Markdown table (with each tract row's largest `bench`
peak RSS), and with --json one object per row.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools" / "export"))


def tract_images(binary, model, images, threads, runs, extra=()):
    cmd = [str(binary), "bench", "--model", str(model), "--threads", str(threads), "--runs", str(runs), "--json"]
    cmd += list(extra)
    for image in images:
        cmd += ["--image", str(image)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    report = json.loads(out.strip().splitlines()[-1])
    return report["inference_ms_median"], report.get("peak_rss_kb")


def tract_capture(binary, model, config, threads, passes):
    cmd = [str(binary), "bench", "--model", str(model), "--threads", str(threads), "--config", str(config)]
    cmd += ["--capture", "models/demo/sim-vlp16.pcap", "--passes", str(passes), "--json"]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    report = json.loads(out.strip().splitlines()[-1])
    return report["total_ms_median"], report["inference_ms_median"]


def timed(fn, inputs, runs):
    fn(inputs[0])
    times = []
    for i in range(runs):
        start = time.perf_counter()
        fn(inputs[i % len(inputs)])
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times))


def onnxruntime(model, grays, threads, runs):
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    inputs = [g.astype(np.float32)[None, None] for g in grays]
    return timed(lambda x: sess.run(None, {"bev": x}), inputs, runs)


def pytorch(checkpoint, grays, threads, runs):
    import torch

    import bevnet
    import reference

    torch.set_num_threads(threads)
    net = bevnet.load_checkpoint(checkpoint)
    return timed(lambda g: reference.forward(net, g), grays, runs)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plain", required=True)
    ap.add_argument("--fast", required=True)
    ap.add_argument("--split", help="split model folder (export.py --split) to time in tract too")
    ap.add_argument("--image", action="append", required=True, help="BEV PNG (repeatable)")
    ap.add_argument("--checkpoint", help="PyTorch checkpoint for the authors' steps (omit to skip)")
    ap.add_argument("--e2e-plain", help="MODEL:CONFIG for `bench --capture`, plain layout")
    ap.add_argument("--e2e-fast", help="MODEL:CONFIG for `bench --capture`, fast layout")
    ap.add_argument("--tract-kernels-too", action="store_true", help="each tract row also with tract's kernels only")
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "bevplace-edge"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=10, help="timed runs per runtime and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    grays = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in args.image]
    rows, rss = {}, {}

    def add(name, value):
        rows.setdefault(name, []).append(value)

    def add_tract(name, model):
        variants = [(name, ())]
        if args.tract_kernels_too:
            variants.append((f"{name}, tract's kernels only", ("--tract-kernels",)))
        for label, extra in variants:
            ms, peak_kb = tract_images(args.binary, model, args.image, args.threads, args.runs, extra)
            add(label, ms)
            rss[label] = max(rss.get(label, 0), peak_kb or 0)

    for _ in range(args.rounds):
        if args.split:
            add_tract("tract, split export", args.split)
        add_tract("tract, fast export", args.fast)
        add_tract("tract, plain export", args.plain)
        add("onnxruntime, plain export", onnxruntime(args.plain, grays, args.threads, args.runs))
        add("onnxruntime, fast export", onnxruntime(args.fast, grays, args.threads, args.runs))
        if args.checkpoint:
            add("PyTorch, the authors' steps", pytorch(args.checkpoint, grays, args.threads, args.runs))
        for label, spec in (("fast", args.e2e_fast), ("plain", args.e2e_plain)):
            if spec:
                model, config = spec.split(":")
                total, inference = tract_capture(args.binary, model, config, args.threads, 1)
                add(f"end to end (bench --capture), {label} export", total)
                add(f"  of which inference, {label} export", inference)
    base = float(np.median(rows["onnxruntime, plain export"]))
    print(f"{args.threads} threads, {len(args.image)} images, {args.rounds} rounds of {args.runs} runs\n")
    print("| what | median ms per scan (per round) | vs onnxruntime plain | peak RSS (bench) |")
    print("|---|---|---|---|")
    for name, values in rows.items():
        med = float(np.median(values))
        per_round = " / ".join(f"{v:.1f}" for v in values)
        peak = f"{rss[name]} kB" if rss.get(name) else "-"
        print(f"| {name} | {med:.1f} ({per_round}) | {med / base:.2f}x | {peak} |")
        if args.json:
            print(json.dumps({"what": name, "median_ms": med, "rounds_ms": values, "peak_rss_kb": rss.get(name)}))


if __name__ == "__main__":
    main()
