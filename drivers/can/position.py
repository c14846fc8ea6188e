"""Position arithmetic for encoder counters (can-encoders.md section 8).

A counter modulo R (R = 2^16 or 2^32 for an incremental counter, 2^(ST+MT) for a multi-turn
absolute encoder) is unwrapped into a continuous count by taking each step as the shortest
way round:

    d = (new - old) mod R;  if d >= R/2: d -= R;  total += d

which is right while the true motion between two frames stays below R/2 (choose the frame
rate for that: 3000 rpm x 8192 steps/rev is about 410 000 steps/s). A step larger than the
plausible maximum (``max_step`` per frame) is a bad read, not a wrap: the frame is rejected and
the state kept. The shaft keeps moving meanwhile, so after k rejected frames in a row the
next frame may have moved up to (k + 1) x max_step from the kept state; without that allowance
one burst of bad reads would leave the state stale and every later frame rejected.
"""

from __future__ import annotations

import math


class Unwrapper:
    """Turns a counter modulo ``modulus`` into a continuous count.

    ``total`` is the continuous count (the first raw value, plus every accepted step);
    ``jumps`` counts frames rejected because their step exceeded ``max_step``; ``wraps``
    counts crossings of the modulus boundary (R - 1 <-> 0), in either direction.
    ``max_step`` (counts per frame, None: no limit) is the largest plausible step.
    """

    # fed 1 000 times a second per encoder: attributes in slots, not a dict, are fewer
    # cache lines to fetch after each sleep
    __slots__ = ("modulus", "max_step", "_half", "total", "jumps", "wraps", "_last",
                 "_rejected_in_a_row")

    def __init__(self, modulus: int, max_step: int | None = None) -> None:
        if modulus < 2:
            raise ValueError(f"modulus must be at least 2, got {modulus}")
        if max_step is not None and max_step < 0:
            raise ValueError(f"max_step must be >= 0, got {max_step}")
        self.modulus = modulus
        self.max_step = max_step
        self._half = modulus // 2 + modulus % 2  # d >= R/2 counts as backwards
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next frame initialises again; counters go to zero."""
        self.total = 0
        self.jumps = 0
        self.wraps = 0
        self._last: int | None = None
        self._rejected_in_a_row = 0

    def resync(self, raw: int) -> int:
        """Take ``raw`` as the position, the short way round from the last one, whatever the
        jump (the shaft really moved: frames were lost, the node restarted); the jump check
        applies again from the next frame."""
        limit, self.max_step = self.max_step, None
        try:
            total = self.feed(raw)
        finally:
            self.max_step = limit
            self._rejected_in_a_row = 0
        assert total is not None
        return total

    def feed(self, raw: int) -> int | None:
        """The continuous count after ``raw``, or None if the frame was rejected as a jump."""
        raw %= self.modulus
        last = self._last
        if last is None:
            self._last = raw
            self.total = raw
            return raw
        d = (raw - last) % self.modulus
        if d >= self._half:
            d -= self.modulus
        if self.max_step is not None:
            if abs(d) > self.max_step * (self._rejected_in_a_row + 1):
                self.jumps += 1
                self._rejected_in_a_row += 1
                return None
            self._rejected_in_a_row = 0
        if (d > 0 and raw < last) or (d < 0 and raw > last):
            self.wraps += 1
        self._last = raw
        self.total += d
        return self.total


def split_turns(position: int, single_turn_bits: int) -> tuple[int, int]:
    """``(turn, step)`` of a multi-turn position laid out as ``turn << ST | step``.

    Works for negative (unwrapped) positions too: the turn is the floor, the step 0..2^ST-1.
    """
    if single_turn_bits < 0:
        raise ValueError(f"single_turn_bits must be >= 0, got {single_turn_bits}")
    return position >> single_turn_bits, position & ((1 << single_turn_bits) - 1)


def counts_to_radians(counts: float, counts_per_rev: int) -> float:
    """Shaft angle in radians of ``counts`` encoder counts (``counts_per_rev`` per turn)."""
    if counts_per_rev <= 0:
        raise ValueError(f"counts_per_rev must be positive, got {counts_per_rev}")
    return counts * (2.0 * math.pi / counts_per_rev)
