"""SIGTERM latency of `bevplace-edge run` on the demo capture with its second half shifted by +3 h
(issue 27 item 3; docs/live.md has the figures).

Usage, from the repository root: python3 tools/live/sigterm_latency.py BINARY [ROUNDS]
Case "skipped gap": default settings, source.loop = true; SIGTERM 0.5 s after the gap warning.
Case "waiting in gap": source.max_gap_s = 86400 (the 3 h gap is waited for); SIGTERM 1 s and 5 s
after the replay says it waits. Prints the time from kill() to the child's exit, per round.
Standard library only.
"""

import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time

binary, rounds = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 3
pcap = bytearray(open("models/demo/sim-vlp16.pcap", "rb").read())
offsets, at = [], 24
while at + 16 <= len(pcap):
    offsets.append(at)
    at += 16 + struct.unpack_from("<I", pcap, at + 8)[0]
for i, at in enumerate(offsets):
    if i >= len(offsets) // 2:
        struct.pack_into("<I", pcap, at, struct.unpack_from("<I", pcap, at)[0] + 3 * 3600)
folder = tempfile.mkdtemp(prefix="sigterm-latency-")
path = os.path.join(folder, "demo-plus-3h.pcap")
open(path, "wb").write(pcap)



def measure(sets, trigger, delay):
    args = [binary, "run", "--config", "config/replay-demo.toml", "--set", f'source.path="{path}"']
    for s in sets:
        args += ["--set", s]
    env = dict(os.environ, RUST_LOG="info")
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    seen = threading.Event()

    def read():
        for line in p.stderr:
            if trigger in line:
                seen.set()

    threading.Thread(target=read, daemon=True).start()
    if not seen.wait(120):
        p.kill()
        return None, "never saw " + trigger
    time.sleep(delay)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=30)
    except subprocess.TimeoutExpired:
        p.kill()
        return None, "did not end within 30 s"
    took = time.monotonic() - t0
    summary = [l for l in p.stdout.read().splitlines() if l.startswith("source:")]
    return took, f"exit {p.returncode}; {summary[0] if summary else 'no source line'}"


print("load average before:", open("/proc/loadavg").read().split()[:3], flush=True)
for name, sets, trigger, delay in [
    ("skipped gap, looping, SIGTERM 0.5 s after the gap", ["source.loop=true"], "timestamp gap of", 0.5),
    ("waiting in the gap (max_gap_s=86400), SIGTERM 1 s into the wait", ["source.max_gap_s=86400.0"], "waiting", 1.0),
    ("waiting in the gap (max_gap_s=86400), SIGTERM 5 s into the wait", ["source.max_gap_s=86400.0"], "waiting", 5.0),
]:
    for r in range(rounds):
        took, note = measure(sets, trigger, delay)
        shown = f"{took * 1000:.0f} ms" if took is not None else "-"
        print(f"{name}, round {r + 1}: SIGTERM to exit {shown} ({note})", flush=True)
shutil.rmtree(folder)
