"""A raw-frame encoder node twin: a disc on a shaft, sending its code in a fixed CAN frame.

The node reads its disc every ``period_s`` and sends one frame with the field at the
configured layout (:class:`drivers.can.raw_frame.RawLayout`) on a CAN bus (a python-can
``virtual`` channel that an adapter twin bridges to a pseudo-terminal). Discs
(:mod:`sims.encoder_disc`): an X4 quadrature counter, or the absolute Gray or binary rings of
the chapter's figure 8.4 with a multi-turn counter.

Faults, the chapter's random and systematic errors and the bus's:

* ``drop_rate``: probability a frame is lost;
* ``boundary_rate``: probability a read is taken while the disc sits on a code boundary
  (some rings switched, others not: one step off with Gray code, up to half the range with
  binary);
* ``skip(n)``: the quadrature counter misses ``n`` counts (a random error that stays);
* ``scale_error``: the shaft turns ``1 + scale_error`` times what the wheel model says (a worn
  or soft tyre: a wrong counts-per-metre calibration, a systematic error);
* ``silence(seconds)``: the node stops sending (power dip, unplugged connector).
"""

from __future__ import annotations

import collections
import random
import threading
import time
from collections.abc import Callable

import can

from drivers.can.raw_frame import RawLayout
from sims.can_time import bus_timestamp
from sims.encoder_disc import AbsoluteDisc, QuadratureDisc


class RawEncoderTwin(threading.Thread):
    """One node on ``bus_channel``."""

    def __init__(self, name: str, bus_channel: str, layout: RawLayout,
                 disc: AbsoluteDisc | QuadratureDisc, shaft: Callable[[int], float],
                 period_s: float = 0.01, seed: int = 0, drop_rate: float = 0.0,
                 boundary_rate: float = 0.0, scale_error: float = 0.0) -> None:
        super().__init__(name=f"twin-{name}", daemon=True)
        self.layout = layout
        self.disc = disc
        self.shaft = shaft
        self.period_ns = int(period_s * 1e9)
        self.drop_rate = drop_rate
        self.boundary_rate = boundary_rate
        self.scale_error = scale_error
        self.rng = random.Random(seed)
        # frames stamped with the instant the node read its disc (sims.can_time)
        self.bus = can.Bus(interface="virtual", channel=bus_channel, receive_own_messages=False,
                           preserve_timestamps=True)
        self.stop_event = threading.Event()
        self.frames_sent = 0
        self.dropped = 0
        # (mono ns the disc was read, the field sent) of the latest frames: for tests, which
        # then know when a reading was measured however late it was received
        self.sent: collections.deque[tuple[int, int]] = collections.deque(maxlen=4096)
        self._silent_until = 0

    def skip(self, counts: int = 1) -> None:
        if not isinstance(self.disc, QuadratureDisc):
            raise ValueError("only a quadrature counter can miss counts")
        self.disc.skip(counts)

    def silence(self, seconds: float) -> None:
        self._silent_until = time.monotonic_ns() + int(seconds * 1e9)

    def measured_at(self, field: int, decode: Callable[[int], int] | None = None) -> int | None:
        """When the latest frame carrying ``field`` (or whose field ``decode`` turns into
        it) was measured [mono ns]; None if none of the latest frames did."""
        for mono_ns, sent in reversed(self.sent.copy()):    # copy: the thread appends
            if (sent if decode is None else decode(sent)) == field:
                return mono_ns
        return None

    def code(self, mono_ns: int) -> int:
        """The field the node sends at ``mono_ns``."""
        revolutions = self.shaft(mono_ns) * (1.0 + self.scale_error)
        if isinstance(self.disc, QuadratureDisc):
            return self.disc.counter(revolutions)
        if self.boundary_rate and self.rng.random() < self.boundary_rate:
            return self.disc.code_on_boundary(revolutions)
        return self.disc.code(revolutions)

    def run(self) -> None:
        next_ns = time.monotonic_ns()
        while not self.stop_event.is_set():
            now = time.monotonic_ns()
            if now < next_ns:
                if self.stop_event.wait((next_ns - now) / 1e9):
                    break
                now = time.monotonic_ns()
            next_ns += self.period_ns
            if next_ns < now:              # fell behind (a stalled host): no burst
                next_ns = now + self.period_ns
            if now < self._silent_until:
                continue
            if self.drop_rate and self.rng.random() < self.drop_rate:
                self.dropped += 1
                continue
            field = self.code(now)
            message = can.Message(arbitration_id=self.layout.can_id,
                                  is_extended_id=self.layout.extended,
                                  data=self.layout.insert(field), timestamp=bus_timestamp(now))
            try:
                self.sent.append((now, field))      # before: a reader may have it at once
                self.bus.send(message)
                self.frames_sent += 1
            except can.CanError:
                self.dropped += 1
            # the node listens to nothing, but a virtual channel queues every other node's
            # frames for it without bound (0.5 MB/s with two 1 kHz nodes): let them go
            while self.bus.recv(0) is not None:
                pass

    def close(self) -> None:
        self.stop_event.set()
        if self.is_alive():
            self.join(timeout=2.0)
        self.bus.shutdown()
