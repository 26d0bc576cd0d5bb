"""Guest instructions per operator kind of a model in tract under qemu-user (issue #28's profile).

    python3 tools/bench/qemu_profile.py --arm ARM_qemu_count --model M.onnx [--model ...] \
        [--kernels both|project|tract] [--jobs 2] [--cpu cortex-a72] [--keep DIR]

ARM_qemu_count: `examples/qemu_count` built for aarch64 (docs/model.md, "aarch64: NEON and
instruction counts"). Per model and kernel choice, `qemu_count profile` runs under qemu with our
plugin (tools/bench/qemu_insn/insn.c) and marks every node's evaluation of one run (one thread,
zeros of the declared input shapes, after an unmarked run). Printed: per operator kind the guest
instructions of that run (each node's minus the cost of an empty pair of marks), share, nodes,
GFLOP by tract's cost model (2 x multiply-adds) and multiply-adds per instruction; then per kind
and node-name stem (0.5 % of the run or more). `--qemu qemu-x86_64 --mark 39` with the x86 build
checks the script on this machine (counts of the x86 code, not aarch64's).
"""

import argparse
import concurrent.futures
import re
from collections import defaultdict
from pathlib import Path

from qemu_insn import GETPID_AARCH64, common_arguments, under_qemu, workspace


def stem(name):
    """A node name up to its first digit, `_` or `.`: what the exporter named it."""
    return re.split(r"[0-9_.]", name, maxsplit=1)[0] or name


def profile(args, lib, folder, model, tract):
    tag = f"{Path(model).name}-{'tract' if tract else 'project'}"
    flag = ["--tract-kernels"] if tract else []
    marks, out = under_qemu(
        lib, args.cpu, folder, tag, [str(args.arm), "profile", str(Path(model).resolve())] + flag, qemu=args.qemu, mark=args.mark
    )
    empty = next(marks[int(b)] - marks[int(a)] for a, b in re.findall(r"^empty (\d+) (\d+)$", out, re.M))
    nodes = []
    for n, kind, fma, name in re.findall(r"^node (\d+) (\S+) (-?\d+) ?(.*)$", out, re.M):
        n = int(n)
        if 2 * n in marks and 2 * n + 1 in marks:
            nodes.append((kind, name, marks[2 * n + 1] - marks[2 * n] - empty, int(fma)))
    return tag, nodes, empty


def table(rows, total, key_names):
    print("| " + " | ".join(key_names) + " | M instructions | share | nodes | GFLOP | multiply-adds an instruction |")
    print("|" + "---|" * (len(key_names) + 5))
    for key, (insn, count, fma) in rows:
        rate = f"{fma / insn:.2f}" if fma > 0 and insn > 0 else "-"
        cells = " | ".join(key)
        print(f"| {cells} | {insn / 1e6:.1f} | {100 * insn / total:.1f}% | {count} | {2 * fma / 1e9:.3f} | {rate} |")


def report(tag, nodes, empty):
    total = sum(n[2] for n in nodes)
    fma = sum(n[3] for n in nodes)
    print(f"\n{tag}: {len(nodes)} nodes, {total / 1e9:.3f} G guest instructions a run "
          f"(empty marks {empty} each), {2 * fma / 1e9:.3f} GFLOP")
    kinds = defaultdict(lambda: [0, 0, 0])
    stems = defaultdict(lambda: [0, 0, 0])
    for kind, name, insn, f in nodes:
        for acc in (kinds[(kind,)], stems[(kind, stem(name))]):
            acc[0] += insn
            acc[1] += 1
            acc[2] += f
    table(sorted(kinds.items(), key=lambda r: -r[1][0]), total, ["kind"])
    print()
    big = [r for r in stems.items() if r[1][0] >= total / 200]
    table(sorted(big, key=lambda r: -r[1][0]), total, ["kind", "stem"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(p, "folder for the qemu logs (default: a temporary one)")
    p.add_argument("--model", action="append", required=True)
    p.add_argument("--qemu", default="qemu-aarch64")
    p.add_argument("--mark", type=int, default=GETPID_AARCH64)
    args = p.parse_args()
    choices = {"both": (True, False), "project": (False,), "tract": (True,)}[args.kernels]
    with workspace(args.keep) as (folder, lib):
        print(f"{args.qemu} -cpu {args.cpu}, 1 thread, one run of each model after an unmarked one")
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            jobs = [pool.submit(profile, args, lib, folder, m, t) for m in args.model for t in choices]
            for job in jobs:
                report(*job.result())


if __name__ == "__main__":
    main()
