"""Faults a serial twin can show, the ones real lines show.

Rates are probabilities per frame; one-shot faults are queued with :meth:`FaultPlan.inject`.

* ``stray``     a 0xFF byte inserted before a frame (MaxBotix lines do this)
* ``drop_cr``   the frame's CR is lost
* ``truncate``  the frame is cut short (line dropped out mid-frame)
* ``garbage``   a burst of random bytes (an inverted-TTL line, or noise after replug)
* ``bad_crc``, ``nak``, ``drop_reply``  telegram devices: a reply with a corrupted CRC, a NAK
  for a good request, a request acknowledged but never answered
* ``silence``   the device stops talking for a while (``silence_s``)
* ``unplug``/``replug``  the port disappears and comes back (handled by the twin's line)
"""

from __future__ import annotations

import random
import threading
from collections import Counter
from dataclasses import dataclass, field

ONE_SHOT = ("stray", "drop_cr", "truncate", "garbage", "bad_crc", "nak", "drop_reply")


@dataclass
class FaultPlan:
    """Random and one-shot line faults, thread safe."""

    stray_rate: float = 0.0
    drop_cr_rate: float = 0.0
    truncate_rate: float = 0.0
    garbage_rate: float = 0.0
    bad_crc_rate: float = 0.0      # telegram twins: corrupt the CRC of a reply
    nak_rate: float = 0.0          # telegram twins: answer a good request with NAK
    drop_reply_rate: float = 0.0   # telegram twins: ACK a request, never reply
    garbage_on_plug: bool = True
    seed: int = 0
    injected: Counter[str] = field(default_factory=Counter)   # faults applied so far
    _pending: Counter[str] = field(default_factory=Counter)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)

    def inject(self, kind: str, count: int = 1) -> None:
        """Queue ``count`` occurrences of a one-shot fault for the next frames."""
        if kind not in ONE_SHOT:
            raise ValueError(f"unknown fault {kind!r}; one of {', '.join(ONE_SHOT)}")
        with self._lock:
            self._pending[kind] += count

    def take(self, kind: str) -> bool:
        """Whether ``kind`` applies to the frame being sent (consumes a queued one-shot)."""
        with self._lock:
            if self._pending[kind] > 0:
                self._pending[kind] -= 1
                self.injected[kind] += 1
                return True
            rate = getattr(self, f"{kind}_rate")
            hit = rate > 0 and self.rng.random() < rate
            if hit:
                self.injected[kind] += 1
            return hit

    def garbage(self, n: int = 8) -> bytes:
        return bytes(self.rng.randrange(256) for _ in range(n))

    def apply(self, frame: bytes, terminator: bytes = b"\r") -> bytes:
        """The bytes actually sent for ``frame`` after this frame's faults."""
        out = frame
        if self.take("drop_cr") and terminator and out.endswith(terminator):
            out = out[: -len(terminator)]
        if self.take("truncate") and len(out) > 1:
            out = out[: self.rng.randrange(1, len(out))]
        if self.take("stray"):
            out = b"\xff" + out
        if self.take("garbage"):
            out = self.garbage() + out
        return out
