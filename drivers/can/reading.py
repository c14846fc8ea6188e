"""The typed output of every encoder driver."""

from __future__ import annotations

import enum
from typing import NamedTuple


class EncoderStatus(enum.IntEnum):
    """Values as published in ``percept_msgs/msg/EncoderStatus.status``."""

    OK = 0
    JUMP = 1          # a frame jumped further than the shaft can turn: rejected, position held
    NODE_LOST = 2     # a CANopen node stopped beating
    EMERGENCY = 3     # the node sent an EMCY with a non-zero code


class EncoderReading(NamedTuple):
    """One position of one shaft.

    ``position_rad`` is continuous (multi-turn, unwrapped) from the first frame or the
    device's absolute zero; ``velocity_rad_s`` from the device (CiA 406 speed) or from the
    last two frames; ``raw`` the value as the frame carried it, ``counts`` the continuous
    count. Stamps in CLOCK_MONOTONIC ns. Immutable; a named tuple rather than a frozen
    dataclass, which sets its twelve fields one ``object.__setattr__`` call at a time: an
    encoder at 1 kHz builds a thousand of these a second.
    """

    joint: str
    position_rad: float
    velocity_rad_s: float
    raw: int
    counts: int
    counts_per_rev: int
    status: EncoderStatus
    jumps: int
    wraps: int
    emergency_code: int
    stamp_mono_ns: int
    receive_mono_ns: int
