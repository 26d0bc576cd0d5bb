"""Reassembles DroneCAN frames read from stdin and decodes them with the dronecan package's DSDL.

Input: one frame per line, "ID_HEX DATA_HEX" (29-bit id). Each complete transfer is checked (tail bytes,
toggle, transfer CRC for multi-frame) by dronecan.transport.Transfer.from_frames and printed as JSON.
"""

import sys

import dronecan
from common import emit
from dronecan import transport


def fields(value):
    """Plain dict/list/number view of a decoded DSDL value."""
    if isinstance(value, transport.CompoundValue):
        return {name: fields(getattr(value, name)) for name in transport.get_fields(value) if not name.startswith("_")}
    if isinstance(value, transport.ArrayValue):
        return [fields(v) for v in value]
    if isinstance(value, transport.PrimitiveValue):
        return value.value
    return value


def main():
    pending = {}
    transfers = []
    errors = []
    for line in sys.stdin:
        if not line.strip():
            continue
        id_hex, data_hex = line.split()
        frame = transport.Frame(int(id_hex, 16), bytes.fromhex(data_hex))
        key = frame.transfer_key
        if frame.start_of_transfer:
            pending[key] = []
        pending.setdefault(key, []).append(frame)
        if frame.end_of_transfer:
            frames = pending.pop(key)
            t = transport.Transfer()
            try:
                t.from_frames(frames)
            except Exception as err:  # a peer reports every failure and goes on
                errors.append(str(err))
                continue
            transfers.append({
                "type": dronecan.get_dronecan_data_type(t.payload).full_name,
                "data_type_id": t.data_type_id,
                "source_node_id": t.source_node_id,
                "priority": t.transfer_priority,
                "transfer_id": t.transfer_id,
                "frames": len(frames),
                "fields": fields(t.payload),
            })
    for t in transfers:
        emit(t)
    emit({"_summary": True, "transfers": len(transfers), "errors": errors, "incomplete": len(pending)})


if __name__ == "__main__":
    main()
