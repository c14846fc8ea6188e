"""ROS 2 (Jazzy) message types and their CDR encoding, through rosbags.

Payloads are little-endian CDR with the 4-byte encapsulation header ``00 01 00 00``, exactly
what rmw_zenoh and rosbag2 carry, so any CDR library decodes them given the type name, which
travels in the Zenoh encoding: ``application/cdr;<pkg>/msg/<Type>``.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import zenoh
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

RANGE = "sensor_msgs/msg/Range"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TEMPERATURE = "sensor_msgs/msg/Temperature"

_T = TYPESTORE.types
Time = _T["builtin_interfaces/msg/Time"]
Header = _T["std_msgs/msg/Header"]
Range = _T[RANGE]
LaserScan = _T[LASER_SCAN]
DiagnosticArray = _T[DIAGNOSTIC_ARRAY]
DiagnosticStatus = _T["diagnostic_msgs/msg/DiagnosticStatus"]
KeyValue = _T["diagnostic_msgs/msg/KeyValue"]
Temperature = _T[TEMPERATURE]

DIAG_OK, DIAG_WARN, DIAG_ERROR, DIAG_STALE = 0, 1, 2, 3


def header(stamp_wall_ns: int, frame_id: str) -> Any:
    sec, nanosec = divmod(stamp_wall_ns, 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def stamp_ns(msg_header: Any) -> int:
    return msg_header.stamp.sec * 1_000_000_000 + msg_header.stamp.nanosec


def serialize(message: Any, msgtype: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(message, msgtype))


def deserialize(payload: bytes, msgtype: str) -> Any:
    return TYPESTORE.deserialize_cdr(payload, msgtype)


@cache
def encoding(msgtype: str) -> zenoh.Encoding:
    """The Zenoh encoding naming the ROS type of a CDR payload."""
    return zenoh.Encoding.APPLICATION_CDR.with_schema(msgtype)


def msgtype_of(enc: zenoh.Encoding) -> str | None:
    """The ROS type named by a sample's encoding, or None when it is not CDR with a schema."""
    text = str(enc)
    prefix = "application/cdr;"
    if text.startswith(prefix) and text[len(prefix):] in TYPESTORE.types:
        return text[len(prefix):]
    return None


def type_hash(msgtype: str) -> str:
    """RIHS01 hash of a type, as rmw_zenoh puts it in its keys."""
    return TYPESTORE.hash_rihs01(msgtype)


def to_plain(message: Any) -> Any:
    """A message as plain Python data (dicts, lists, floats) for JSON or printing."""
    import numpy as np

    if hasattr(message, "__dataclass_fields__"):
        return {name: to_plain(getattr(message, name)) for name in message.__dataclass_fields__
                if not name.startswith("__") and not name.isupper()}
    if isinstance(message, np.ndarray):
        return [to_plain(v) for v in message.tolist()]
    if isinstance(message, list | tuple):
        return [to_plain(v) for v in message]
    if isinstance(message, np.generic):
        return message.item()
    return message
