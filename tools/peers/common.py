"""Shared helpers for the peer scripts: read a serial device until enough data arrived, print JSON."""

import json
import math
import os
import select
import time


def clean(value):
    """JSON-safe copy: NaN and infinities become strings, bytes become lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    return value


def open_raw(path):
    """Opens a tty read-only, puts it in raw mode without flushing, and prints READY for the writer."""
    import termios
    import tty

    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY)
    tty.setraw(fd, termios.TCSANOW)
    print("READY", flush=True)
    return fd


def read_until(fd, done, timeout_s):
    """Reads chunks and hands each to done(chunk) until it returns True or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if not ready:
            continue
        try:
            chunk = os.read(fd, 4096)
        except OSError:
            break
        if not chunk:
            break
        if done(chunk):
            return True
    return False


def emit(obj):
    print(json.dumps(clean(obj)), flush=True)
