"""Raw-frame encoder session: nodes that send a fixed frame layout on a CAN bus.

Every encoder on the bus has its own CAN id; the session reads frames, picks the field
(:class:`~drivers.can.raw_frame.RawLayout`), decodes it (X4 counter, Gray or binary absolute
code: :class:`~drivers.can.raw_frame.RawEncoderCodec`) and unwraps it into a continuous
count. A change larger than the shaft can turn between two frames (``max_step`` counts) is a
read error, not a wrap: the frame is rejected and counted, the position held; after three
rejected frames in a row that agree with each other the new position is taken (the shaft
moved while frames were lost) and the resync counted. Velocity is taken over at least half a
frame period (frames read in one batch carry no timing); stamps never go backwards. Velocity is the
count difference over the stamp difference of the last two accepted frames.

Stamp: receive time minus ``latency_s`` (the frame's wire time plus the adapter's delay).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can

from drivers.can.position import Unwrapper
from drivers.can.raw_frame import RawEncoderCodec, RawLayout
from drivers.can.reading import EncoderReading, EncoderStatus
from drivers.errors import ProtocolError, TransportError
from drivers.session import ChannelStats, Measurement

RESYNC_AFTER = 3   # consecutive rejected frames that agree: the position really moved


@dataclass
class RawEncoder:
    """One raw-frame encoder: its frame, its code, its calibration."""

    name: str
    joint: str
    layout: RawLayout
    codec: RawEncoderCodec
    counts_per_rev: int
    max_step: int
    invert: bool = False
    latency_s: float = 0.0
    unwrapper: Unwrapper = field(init=False)
    stats: ChannelStats = field(default_factory=lambda: ChannelStats(
        extra={"jumps": 0, "wraps": 0}))
    period_s: float = 0.01
    _last: tuple[int, int] | None = None   # (counts, stamp ns) the velocity is taken from
    rejected: list[int] = field(default_factory=list)   # raw values rejected in a row
    last_stamp_ns: int = 0
    velocity: float = 0.0

    def __post_init__(self) -> None:
        self.unwrapper = Unwrapper(self.codec.modulus, self.max_step)


class RawEncoderSession:
    """Every raw-frame encoder on one CAN bus."""

    def __init__(self, open_bus: Callable[..., can.BusABC], encoders: Sequence[RawEncoder],
                 stop: threading.Event | None = None) -> None:
        self.open_bus = open_bus
        self.encoders = {e.layout.can_id: e for e in encoders}
        self._by_name = {e.name: e for e in encoders}
        self.channels = tuple(e.name for e in encoders)
        self.stop = stop or threading.Event()
        self.bus: can.BusABC | None = None

    def open(self) -> None:
        filters = [{"can_id": e.layout.can_id, "extended": e.layout.extended,
                    "can_mask": 0x1FFFFFFF if e.layout.extended else 0x7FF}
                   for e in self.encoders.values()]
        self.bus = self.open_bus(can_filters=filters)
        for encoder in self.encoders.values():
            # a reconnect starts a fresh count: the frames missed in between are unknown
            encoder.unwrapper.reset()
            encoder._last = None
            encoder.rejected.clear()
            encoder.velocity = 0.0

    def close(self) -> None:
        if self.bus is not None:
            bus, self.bus = self.bus, None
            with contextlib.suppress(can.CanError, OSError):
                bus.shutdown()

    def stats(self, channel: str) -> ChannelStats:
        encoder = self._by_name[channel]
        encoder.stats.extra.update(jumps=encoder.unwrapper.jumps,
                                   wraps=encoder.unwrapper.wraps)
        return encoder.stats

    def poll(self) -> list[Measurement]:
        if self.bus is None:
            raise TransportError("bus not open")
        try:
            message = self.bus.recv(timeout=0.1)
        except (can.CanError, OSError) as exc:
            raise TransportError(f"CAN receive failed: {exc}") from exc
        receive = time.monotonic_ns()
        out: list[Measurement] = []
        while message is not None:
            reading = self._decode(message, receive)
            if reading is not None:
                out.append(reading)
            try:
                message = self.bus.recv(timeout=0.0)   # drain what is queued
            except (can.CanError, OSError) as exc:
                raise TransportError(f"CAN receive failed: {exc}") from exc
        return out

    @staticmethod
    def _agree(encoder: RawEncoder) -> bool:
        """Consecutive rejected values within ``max_step`` of each other (modulo the range)."""
        modulus = encoder.codec.modulus
        values = encoder.rejected
        for a, b in zip(values, values[1:], strict=False):
            d = (b - a) % modulus
            if min(d, modulus - d) > encoder.max_step:
                return False
        return True

    def _decode(self, message: can.Message, receive_ns: int) -> Measurement | None:
        encoder = self.encoders.get(message.arbitration_id)
        if encoder is None or message.is_remote_frame or message.is_error_frame:
            return None
        try:
            field_value = encoder.layout.extract(bytes(message.data))
        except ProtocolError:
            encoder.stats.bad_frames += 1
            return None
        raw = encoder.codec.decode(field_value)
        counts = encoder.unwrapper.feed(raw)
        if counts is None:
            encoder.rejected.append(raw)
            del encoder.rejected[:-RESYNC_AFTER]
            if len(encoder.rejected) == RESYNC_AFTER and self._agree(encoder):
                # the rejected frames agree with each other: the shaft really is elsewhere
                # (frames were lost, the node restarted): take the new position, count it
                counts = encoder.unwrapper.resync(raw)
                encoder.stats.extra["resyncs"] = encoder.stats.extra.get("resyncs", 0) + 1
                encoder.rejected.clear()
                encoder._last = None
        else:
            encoder.rejected.clear()
        # frames read in one batch share a receive time: keep each encoder's stamps rising
        stamp = max(receive_ns - int(encoder.latency_s * 1e9), encoder.last_stamp_ns + 1)
        encoder.last_stamp_ns = stamp
        status = EncoderStatus.OK
        if counts is None:
            encoder.stats.bad_frames += 1
            status = EncoderStatus.JUMP
            counts = encoder.unwrapper.total
        else:
            encoder.stats.frames += 1
        sign = -1.0 if encoder.invert else 1.0
        velocity = encoder.velocity
        if status is EncoderStatus.OK:
            if encoder._last is None:
                encoder._last = (counts, stamp)
            else:
                # over at least half a period: frames of one batch carry no timing
                dt = (stamp - encoder._last[1]) / 1e9
                if dt >= encoder.period_s / 2:
                    velocity = sign * (counts - encoder._last[0]) * math.tau / (
                        encoder.counts_per_rev * dt)
                    encoder._last = (counts, stamp)
        encoder.velocity = velocity
        return Measurement(encoder.name, EncoderReading(
            joint=encoder.joint, position_rad=sign * counts * math.tau / encoder.counts_per_rev,
            velocity_rad_s=velocity, raw=raw, counts=counts,
            counts_per_rev=encoder.counts_per_rev, status=status,
            jumps=encoder.unwrapper.jumps, wraps=encoder.unwrapper.wraps, emergency_code=0,
            stamp_mono_ns=stamp, receive_mono_ns=receive_ns))
