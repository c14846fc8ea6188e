"""Hand-written CDR for the one message a 1 kHz stream publishes: ``sensor_msgs/msg/JointState``.

rosbags builds a message object and serialises it (about 28 us a JointState with numpy
arrays); this writes the same bytes directly (a test checks them against rosbags byte for
byte). Little-endian CDR with the ``00 01 00 00`` encapsulation header; alignment is
relative to the byte after the header: strings and sequence lengths on 4, doubles on 8.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

HEADER = b"\x00\x01\x00\x00"


class _Writer:
    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0

    def align(self, n: int) -> None:
        pad = -self.size % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.size += pad

    def raw(self, data: bytes) -> None:
        self.parts.append(data)
        self.size += len(data)

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self.align(4)
        self.raw(struct.pack("<I", len(data)) + data)

    def doubles(self, values: Sequence[float]) -> None:
        self.align(4)
        self.raw(struct.pack("<I", len(values)))
        if values:
            self.align(8)
            self.raw(struct.pack(f"<{len(values)}d", *values))


def joint_state(stamp_wall_ns: int, frame_id: str, names: Sequence[str],
                positions: Sequence[float], velocities: Sequence[float] = (),
                efforts: Sequence[float] = ()) -> bytes:
    """CDR of a ``sensor_msgs/msg/JointState`` (positions [rad], velocities [rad/s])."""
    sec, nanosec = divmod(stamp_wall_ns, 1_000_000_000)
    w = _Writer()
    w.raw(struct.pack("<iI", sec, nanosec))
    w.string(frame_id)
    w.align(4)
    w.raw(struct.pack("<I", len(names)))
    for name in names:
        w.string(name)
    w.doubles(positions)
    w.doubles(velocities)
    w.doubles(efforts)
    return HEADER + b"".join(w.parts)
