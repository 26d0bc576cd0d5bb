"""Reads MAVLink 2 from a tty with pymavlink's parser and prints one JSON object per message.

Usage: mavlink_peer.py DEVICE COUNT [TIMEOUT_S]. The last line is a summary with the receive error count.
"""

import sys

from common import emit, open_raw, read_until
from pymavlink.dialects.v20 import common as mavlink2


def main():
    device, count = sys.argv[1], int(sys.argv[2])
    timeout_s = float(sys.argv[3]) if len(sys.argv) > 3 else 10.0
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    fd = open_raw(device)
    messages = []
    bad = []

    def feed(chunk):
        for msg in mav.parse_buffer(chunk) or []:
            if msg.get_type() == "BAD_DATA":
                bad.append(str(msg))
                continue
            fields = msg.to_dict()
            fields["_msgid"] = msg.get_msgId()
            fields["_sys"] = msg.get_srcSystem()
            fields["_comp"] = msg.get_srcComponent()
            fields["_seq"] = msg.get_seq()
            fields["_crc"] = msg.get_crc()
            fields["_stx"] = msg.get_msgbuf()[0]
            messages.append(fields)
        return len(messages) >= count

    read_until(fd, feed, timeout_s)
    for m in messages:
        emit(m)
    emit({"_summary": True, "messages": len(messages), "bad": bad, "errors": mav.total_receive_errors})


if __name__ == "__main__":
    main()
