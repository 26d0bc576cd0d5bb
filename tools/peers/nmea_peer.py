"""Reads NMEA 0183 lines from a tty, parses each with pynmea2 (checksum checked), prints JSON per sentence.

Usage: nmea_peer.py DEVICE COUNT [TIMEOUT_S]. The last line is a summary with the parse failures.
"""

import sys

import pynmea2
from common import emit, open_raw, read_until


def main():
    device, count = sys.argv[1], int(sys.argv[2])
    timeout_s = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
    fd = open_raw(device)
    pending = bytearray()
    sentences = []
    failures = []

    def feed(chunk):
        pending.extend(chunk)
        while b"\n" in pending:
            line, _, rest = pending.partition(b"\n")
            pending[:] = rest
            text = line.decode("ascii").strip()
            if not text:
                continue
            try:
                msg = pynmea2.parse(text, check=True)
            except pynmea2.ParseError as err:
                failures.append("%s: %s" % (text, err))
                continue
            out = {"type": msg.sentence_type, "talker": msg.talker, "raw": text, "crlf": line.endswith(b"\r")}
            for name in [f[1] for f in msg.fields]:
                out[name] = getattr(msg, name)
            if msg.sentence_type in ("GGA", "RMC") and getattr(msg, "lat", ""):
                out["latitude"] = msg.latitude
                out["longitude"] = msg.longitude
            if hasattr(msg, "timestamp") and msg.timestamp is not None:
                out["time"] = msg.timestamp.isoformat()
            if msg.sentence_type == "RMC" and msg.datestamp is not None:
                out["date"] = msg.datestamp.isoformat()
            sentences.append({k: (v if isinstance(v, (int, float, str, bool)) or v is None else str(v))
                              for k, v in out.items()})
        return len(sentences) + len(failures) >= count

    read_until(fd, feed, timeout_s)
    for s in sentences:
        emit(s)
    emit({"_summary": True, "sentences": len(sentences), "failures": failures})


if __name__ == "__main__":
    main()
