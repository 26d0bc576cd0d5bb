"""Guest instruction counts of the aarch64 build under qemu-user, project's kernels vs tract's.

    python3 tools/bench/qemu_insn.py --arm ARM_qemu_count --x86 X86_qemu_count \
        [--model M ...] [--image IMG.png ...] [--convs MODEL] [--groups MODEL ...] [--reps R] [--jobs 2] [--cpu cortex-a72] \
        [--kernels both|project|tract] [--keep DIR]

ARM_qemu_count / X86_qemu_count: `examples/qemu_count` built for aarch64 (run under qemu) and for
this machine (the reference descriptors). The plugin (tools/bench/qemu_insn/insn.c) is compiled
with gcc into a temporary folder.

`--model`: per model and kernel choice (the project's, `--tract-kernels`), the images described
under qemu with one thread; printed: guest instructions of each scan (between the example's
marks, loading excluded), and the cosine of every aarch64 descriptor with the x86 one of the same
image and kernels. `--convs`: per distinct shape of that model's 5x5 convolutions, instructions of
one run with tract's `Conv` and with the project's kernel, and the ratio (the aarch64 gate's data).
`--groups`: the same for every distinct shape of that model's group convolutions (tract's slices,
products and concatenation against `ProjectGroupConv3x3`).
"""

import argparse
import concurrent.futures
import contextlib
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
GETPID_AARCH64 = 172


def plugin(folder):
    lib = Path(folder) / "libinsn.so"
    src = ROOT / "tools/bench/qemu_insn/insn.c"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-o", str(lib), str(src)], check=True)
    return lib


def common_arguments(p, keep_help):
    """The options of both qemu scripts: the aarch64 binary, jobs, CPU model, kernels, log folder."""
    p.add_argument("--arm", type=Path, required=True)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--cpu", default="cortex-a72")
    p.add_argument("--kernels", choices=["both", "project", "tract"], default="both")
    p.add_argument("--keep", type=Path, help=keep_help)


@contextlib.contextmanager
def workspace(keep):
    """The folder for the qemu logs (`keep`, else a temporary one) and the plugin built in it."""
    if keep:
        keep.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as temporary:
        folder = str(keep or temporary)
        yield folder, plugin(folder)


def under_qemu(lib, cpu, folder, name, args, qemu="qemu-aarch64", mark=GETPID_AARCH64):
    """Runs the example under `qemu` with the plugin; returns {mark: count} and stdout."""
    log = Path(folder) / f"{name}.log"
    cmd = [qemu, "-cpu", cpu, "-plugin", f"{lib},mark={mark}", "-d", "plugin", "-D", str(log)]
    out = subprocess.run(cmd + args, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    marks = {int(a): int(b) for a, b in re.findall(r"^insn mark (\d+) (\d+)$", log.read_text(), re.M)}
    return marks, out


def cosines(a, b):
    a, b = a.astype(np.float64), b.astype(np.float64)
    return (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))


def describe(args, lib, folder, model, tract):
    tag = f"{Path(model).name}-{'tract' if tract else 'project'}"
    flag = ["--tract-kernels"] if tract else []
    images = [str(i) for i in args.image]
    arm_npy, x86_npy = Path(folder) / f"{tag}-arm.npy", Path(folder) / f"{tag}-x86.npy"
    marks, _ = under_qemu(lib, args.cpu, folder, tag, [str(args.arm), "describe", model, str(arm_npy)] + flag + images)
    subprocess.run([str(args.x86), "describe", model, str(x86_npy)] + flag + images, check=True, capture_output=True)
    per_scan = [marks[2 * i + 1] - marks[2 * i] for i in range(len(images))]
    cos = cosines(np.load(arm_npy), np.load(x86_npy))
    diff = np.abs(np.load(arm_npy) - np.load(x86_npy)).max()
    return tag, per_scan, cos, diff


def convs(args, lib, folder):
    marks, out = under_qemu(lib, args.cpu, folder, "convs", [str(args.arm), "convs", args.convs, str(args.reps)])
    rows = []
    for line in out.splitlines():
        m = re.match(r"shape (\d+) (\d+) (\d+) (\d+) count (\d+) reps (\d+) marks (\d+) (\d+)$", line)
        if m:
            cin, cout, h, w, count, reps, t, o = map(int, m.groups())
            tract = (marks[t + 1] - marks[t]) / reps
            ours = (marks[o + 1] - marks[o]) / reps
            rows.append((cin, cout, h, w, count, tract, ours))
    return rows


def groups(args, lib, folder, model):
    name = f"groups-{Path(model).stem}"
    marks, out = under_qemu(lib, args.cpu, folder, name, [str(args.arm), "groups", model, str(args.reps)])
    rows = []
    pattern = r"group (\d+) (\d+) (\d+) relu (\d) shortcut (\d+) count (\d+) reps (\d+) marks (\d+) (\d+) diff (\S+)$"
    for line in out.splitlines():
        m = re.match(pattern, line)
        if m:
            n, cin, cout, relu, short, count, reps, t, o = map(int, m.groups()[:9])
            tract = (marks[t + 1] - marks[t]) / reps
            ours = (marks[o + 1] - marks[o]) / reps
            rows.append((n, cin, cout, relu, short, count, tract, ours, m.group(10)))
    return model, rows


def print_groups(args, model, rows):
    print(f"\n{model}: one run of each group convolution shape ({args.reps} counted), guest instructions")
    print("| keypoints, cin -> cout (count) | tract | project | tract / project | max abs diff |")
    print("|---|---|---|---|---|")
    sums = [0.0, 0.0]
    for n, cin, cout, relu, short, count, tract, ours, diff in rows:
        sums[0] += tract * count
        sums[1] += ours * count
        what = f"{n}, {cin} -> {cout}" + (f" + 1x1 of {short}" if short else "") + (" + ReLU" if relu else "")
        print(f"| {what} ({count}) | {tract / 1e6:.2f} M | {ours / 1e6:.2f} M | {tract / ours:.2f}x | {diff} |")
    print(f"| all (each shape x its count) | {sums[0] / 1e9:.3f} G | {sums[1] / 1e9:.3f} G | {sums[0] / sums[1]:.2f}x | |")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    common_arguments(p, "folder for the qemu logs and descriptors (default: a temporary one)")
    p.add_argument("--x86", type=Path, required=True)
    p.add_argument("--model", action="append", default=[])
    p.add_argument("--image", action="append", type=Path, default=[])
    p.add_argument("--convs")
    p.add_argument("--groups", action="append", default=[])
    p.add_argument("--reps", type=int, default=1)
    args = p.parse_args()
    choices = {"both": (False, True), "project": (False,), "tract": (True,)}[args.kernels]
    with workspace(args.keep) as (folder, lib):
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            conv_job = pool.submit(convs, args, lib, folder) if args.convs else None
            group_jobs = [pool.submit(groups, args, lib, folder, m) for m in args.groups]
            jobs = [pool.submit(describe, args, lib, folder, m, t) for m in args.model for t in choices]
            if args.model:
                print(f"{len(args.image)} images, qemu-aarch64 -cpu {args.cpu}, 1 thread")
                print("| model, kernels | guest instructions a scan (each image) | min cosine vs x86 | max abs diff |")
                print("|---|---|---|---|")
            for job in jobs:
                tag, per_scan, cos, diff = job.result()
                counts = " / ".join(f"{c / 1e9:.3f} G" for c in per_scan)
                print(f"| {tag} | {counts} | {cos.min():.10f} | {diff:.1e} |", flush=True)
            if conv_job:
                rows = conv_job.result()
                print(f"\n{args.convs}: one run of each shape ({args.reps} counted), guest instructions")
                print("| cin -> cout, rows x cols (count) | tract | project | tract / project |")
                print("|---|---|---|---|")
                sums = [0.0, 0.0]
                for cin, cout, h, w, count, tract, ours in rows:
                    sums[0] += tract * count
                    sums[1] += ours * count
                    print(f"| {cin} -> {cout}, {h} x {w} ({count}) | {tract / 1e6:.2f} M | {ours / 1e6:.2f} M | {tract / ours:.2f}x |")
                print(f"| all (each shape x its count) | {sums[0] / 1e9:.3f} G | {sums[1] / 1e9:.3f} G | {sums[0] / sums[1]:.2f}x |")
            for job in group_jobs:
                print_groups(args, *job.result())


if __name__ == "__main__":
    main()
