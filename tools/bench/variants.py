"""The variants table: cheaper exports of the paper graph (export.py --fast --keypoint-step / --crop /
--first-scale) against the paper graph, on the paper protocol (KITTI and KITTIRot 00: database
0..3000, queries 3200..4541; 06: 0..600 and 800..1101; a positive within 5 m).

    python3 tools/bench/variants.py --paper PAPER.onnx VARIANT.onnx... [--binary B] [--json]

- recall@1 and recall@1% of the paper graph: `bevplace-edge eval-bev` (tract, its descriptor cache);
- recall of each variant: descriptors from onnxruntime (two processes of one thread each: about 2.5x
  tract's rate, so that a variant's 10,484 images take minutes), cached in target/variant-cache;
  `--check-tract SEQ` also runs eval-bev on the first variant for that sequence, to compare the two;
- cosine to the paper graph: onnxruntime, every 100th image of the four sequences;
- speed: tract (`bevplace-edge bench`, 2 threads), all models in alternating rounds.
"""

import argparse
import hashlib
import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools" / "export"))

import acceptance  # noqa: E402  (tools/bench, the script's own folder)
import reference  # noqa: E402

SEQUENCES = {
    "KITTI 00": ("KITTI/00", range(0, 3000), range(3200, 4541)),
    "KITTI 06": ("KITTI/06", range(0, 600), range(800, 1101)),
    "KITTIRot 00": ("KITTIRot/00", range(0, 3000), range(3200, 4541)),
    "KITTIRot 06": ("KITTIRot/06", range(0, 600), range(800, 1101)),
}
POSITIVE_M = 5.0
CACHE = ROOT / "target" / "variant-cache"

_session = None


def _init(model):
    global _session
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    _session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])


def _describe(paths):
    out = []
    for p in paths:
        gray = reference.read_gray(p).astype(np.float32)[None, None]
        out.append(_session.run(None, {"bev": gray})[0][0])
    return np.stack(out)


def describe(model, paths, workers=2):
    """Descriptors [len(paths), D] of the images in onnxruntime, cached by model and image list."""
    key = hashlib.sha256(Path(model).read_bytes() + "\n".join(map(str, paths)).encode()).hexdigest()[:20]
    cached = CACHE / f"{key}.npy"
    if cached.exists():
        return np.load(cached)
    chunks = [paths[i : i + 64] for i in range(0, len(paths), 64)]
    with ProcessPoolExecutor(workers, initializer=_init, initargs=(str(model),)) as pool:
        desc = np.concatenate(list(pool.map(_describe, chunks)))
    CACHE.mkdir(parents=True, exist_ok=True)
    np.save(cached, desc)
    return desc


def positions(seq_dir):
    """Planar positions (the x and y translations of the 3x4 poses, as eval-bev reads them) per frame."""
    poses = np.loadtxt(seq_dir / "pose.txt")
    return poses[:, [3, 7]]


def recall(db, db_pos, queries, q_pos):
    """eval-bev's recall@1 and recall@1% (queries without a positive are not counted)."""
    k = max(int(round(len(db) / 100.0)), 1)
    dist2 = ((q_pos[:, None, :] - db_pos[None, :, :]) ** 2).sum(-1)
    positive = dist2 < POSITIVE_M**2
    counted = positive.any(1)
    d = (queries.astype(np.float64) ** 2).sum(1)[:, None] + (db.astype(np.float64) ** 2).sum(1)[None, :]
    d -= 2.0 * queries.astype(np.float64) @ db.astype(np.float64).T
    order = np.argsort(d, axis=1, kind="stable")[:, :k]
    top1 = positive[np.arange(len(queries)), order[:, 0]]
    topk = np.take_along_axis(positive, order, 1).any(1)
    n = int(counted.sum())
    return float(top1[counted].sum() / n), float(topk[counted].sum() / n), n


def variant_recall(model, shared):
    out = {}
    for name, (sub, db, query) in SEQUENCES.items():
        seq = shared / "datasets" / "kitti_bev" / sub
        frames = list(db) + list(query)
        desc = describe(model, [seq / "imgs" / f"{f:06d}.png" for f in frames])
        pos = positions(seq)[frames]
        r1, r1pct, n = recall(desc[: len(db)], pos[: len(db)], desc[len(db) :], pos[len(db) :])
        out[name] = {"recall_at_1": r1, "recall_at_1pct": r1pct, "queries": n, "source": "onnxruntime"}
    return out


def eval_bev(binary, model, shared, name):
    sub, db, query = SEQUENCES[name]
    cmd = [str(binary), "eval-bev", "--model", str(model), "--seq", str(shared / "datasets" / "kitti_bev" / sub)]
    cmd += ["--db", f"{db.start}..{db.stop}", "--query", f"{query.start}..{query.stop}", "--json"]
    report = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout)
    return {k: report[k] for k in ("recall_at_1", "recall_at_1pct", "queries")} | {"source": "tract"}


def cosines(paper, model, shared):
    paths = []
    for sub, db, query in SEQUENCES.values():
        seq = shared / "datasets" / "kitti_bev" / sub
        paths += [seq / "imgs" / f"{f:06d}.png" for f in list(db)[::100] + list(query)[::100]]
    a, b = describe(paper, paths), describe(model, paths)
    cos = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return float(cos.min()), float(np.median(cos)), len(paths)


def speeds(binary, models, image, rounds, runs):
    times = {m: [] for m in models}
    for _ in range(rounds):
        for m in models:
            times[m].append(acceptance.tract_images(binary, m, [image], 2, runs)[0])
    return {m: float(np.median(v)) for m, v in times.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--paper", required=True, help="the paper graph (fast layout)")
    ap.add_argument("variants", nargs="+")
    ap.add_argument("--shared", default=str(ROOT.parent / "shared"))
    ap.add_argument("--binary", default=str(ROOT / "target" / "release" / "bevplace-edge"))
    ap.add_argument("--check-tract", action="append", default=[], choices=list(SEQUENCES))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    shared = Path(args.shared)
    image = shared / "datasets" / "kitti_bev" / "KITTI" / "00" / "imgs" / "000000.png"
    rows = [{"model": args.paper, "recall": {n: eval_bev(args.binary, args.paper, shared, n) for n in SEQUENCES}}]
    for v in args.variants:
        row = {"model": v, "recall": variant_recall(v, shared)}
        row["cosine_min"], row["cosine_median"], row["cosine_images"] = cosines(args.paper, v, shared)
        checks = args.check_tract if v == args.variants[0] else []
        row["tract_check"] = {n: eval_bev(args.binary, v, shared, n) for n in checks}
        rows.append(row)
    ms = speeds(args.binary, [r["model"] for r in rows], image, args.rounds, args.runs)
    base = rows[0]["recall"]
    print(f"tract bench, 2 threads, {args.rounds} alternating rounds of {args.runs} runs on {image.name}\n")
    heads = " | ".join(f"{n} R@1 (R@1%)" for n in SEQUENCES)
    print(f"| model | ms per scan (tract) | speed-up | {heads} | cosine to paper (min / median) |")
    print("|---|---|---|" + "---|" * len(SEQUENCES) + "---|")
    for r in rows:
        cells = []
        for n in SEQUENCES:
            rec = r["recall"][n]
            delta = 100 * (rec["recall_at_1"] - base[n]["recall_at_1"])
            mark = "" if r is rows[0] else f" {delta:+.2f}"
            cells.append(f"{rec['recall_at_1']:.4f}{mark} ({rec['recall_at_1pct']:.4f})")
        cos = "1" if r is rows[0] else f"{r['cosine_min']:.4f} / {r['cosine_median']:.4f}"
        speed = ms[rows[0]["model"]] / ms[r["model"]]
        print(f"| {Path(r['model']).name} | {ms[r['model']]:.1f} | {speed:.2f}x | " + " | ".join(cells) + f" | {cos} |")
    for r in rows[1:]:
        for n, rec in r["tract_check"].items():
            ort_rec = r["recall"][n]
            tract = f"tract R@1 {rec['recall_at_1']:.4f} (R@1% {rec['recall_at_1pct']:.4f})"
            ort_text = f"onnxruntime {ort_rec['recall_at_1']:.4f} ({ort_rec['recall_at_1pct']:.4f})"
            print(f"check {Path(r['model']).name} {n}: {tract}, {ort_text}")
    if args.json:
        for r in rows:
            print(json.dumps(r | {"ms_per_scan": ms[r["model"]]}))


if __name__ == "__main__":
    main()
