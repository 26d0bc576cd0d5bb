#!/usr/bin/env python3
"""Fill the evaluation commands' descriptor cache with onnxruntime, which runs the same ONNX file
about twice as fast as tract on x86 (docs/model.md, "Speed"): the cache that `eval`, `track-eval`,
`eval-bev` and `map build --bev-dir` read (src/eval/cache.rs: file `<sha256(model)[:16]>.bin`,
header `BEVDC1` + u32 length, records of sha256(png)[:16] + little-endian f32 descriptor).

    tools/bench/ort_cache.py --model M.onnx --images DIR --frames A..B [A..B ...] \
        [--cache target/descriptor-cache] [--threads 2]

Images already in the cache are skipped; records are appended under the same exclusive lock the
binary takes, so both may share the cache.
"""

import argparse
import fcntl
import hashlib
import struct
import sys
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

MAGIC = b"BEVDC1"


def frames(ranges):
    for r in ranges:
        a, b = (int(v) for v in r.split(".."))
        yield from range(a, b)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--images", type=Path, required=True, help="folder of NNNNNN.png")
    ap.add_argument("--frames", nargs="+", required=True, help="ranges A..B (B excluded)")
    ap.add_argument("--cache", type=Path, default=Path("target/descriptor-cache"))
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(str(args.model), options, providers=["CPUExecutionProvider"])
    dim = session.get_outputs()[0].shape[-1]
    if not isinstance(dim, int):
        sys.exit(f"{args.model}: the output's length is not fixed")

    args.cache.mkdir(parents=True, exist_ok=True)
    path = args.cache / (hashlib.sha256(args.model.read_bytes()).digest()[:16].hex() + ".bin")
    record = 16 + 4 * dim
    with open(path, "a+b") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        f.seek(0)
        data = f.read()
        if data:
            if data[:6] != MAGIC or struct.unpack("<I", data[6:10])[0] != dim:
                sys.exit(f"{path}: not a cache of {dim}-d descriptors")
            usable = 10 + (len(data) - 10) // record * record
            f.truncate(usable)
            known = {data[i : i + 16] for i in range(10, usable, record)}
        else:
            f.write(MAGIC + struct.pack("<I", dim))
            known = set()
        fcntl.flock(f, fcntl.LOCK_UN)

        added = 0
        for i in frames(args.frames):
            png = (args.images / f"{i:06d}.png").read_bytes()
            key = hashlib.sha256(png).digest()[:16]
            if key in known:
                continue
            image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
            bev = image.astype(np.float32)[None, None]
            (descriptor,) = session.run(None, {session.get_inputs()[0].name: bev})
            fcntl.flock(f, fcntl.LOCK_EX)
            f.seek(0, 2)
            f.write(key + descriptor.astype("<f4").reshape(-1).tobytes())
            f.flush()
            fcntl.flock(f, fcntl.LOCK_UN)
            known.add(key)
            added += 1
    print(f"{path}: {added} descriptors added, {len(known)} in all")


if __name__ == "__main__":
    main()
