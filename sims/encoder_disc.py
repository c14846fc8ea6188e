"""Encoder discs driven by a shaft angle (textbook figure 8.4), for encoder twins and tests.

:class:`AbsoluteDisc` has ST + MT concentric code rings (ring k carries bit k of the code
word); the code of shaft position p = floor(revolutions x 2^ST) mod 2^(ST+MT) is p in plain
binary, or gray(p). When the read head sits on a boundary between two code words, every ring
whose bit changes there may be read either side of its edge: for Gray exactly one ring changes,
so the read is at most one step wrong; for binary up to every ring changes
(0111 1111 -> 1000 0000 can read 1111 1111, half the range away).

:class:`QuadratureDisc` is an incremental disc with ``lines_per_rev`` lines and two heads A
and B a quarter line apart, counted X4 (every edge of A and B: 4 counts per line). A missed
edge (``skip``) loses a count for good: the incremental encoder's random error.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.can.gray import gray_encode

# (A, B) for X4 phase 0..3 of one line, moving forwards: 00 -> 01 -> 11 -> 10 -> 00
QUADRATURE_CYCLE: tuple[tuple[int, int], ...] = ((0, 0), (0, 1), (1, 1), (1, 0))


class AbsoluteDisc:
    """An absolute (optionally multi-turn) code disc of ``single_turn_bits`` +
    ``multi_turn_bits`` rings, binary or Gray-coded; ``seed`` drives boundary reads."""

    def __init__(
        self, single_turn_bits: int, multi_turn_bits: int, gray: bool, seed: int = 0
    ) -> None:
        if single_turn_bits < 1 or multi_turn_bits < 0 or single_turn_bits + multi_turn_bits > 64:
            raise ValueError(
                f"need 1 <= ST, 0 <= MT, ST + MT <= 64; got {single_turn_bits}, {multi_turn_bits}"
            )
        self.single_turn_bits = single_turn_bits
        self.multi_turn_bits = multi_turn_bits
        self.bits = single_turn_bits + multi_turn_bits
        self.gray = gray
        self.modulus = 1 << self.bits
        self._rng = np.random.default_rng(seed)

    @property
    def steps_per_rev(self) -> int:
        """Positions per revolution: 2^ST."""
        return 1 << self.single_turn_bits

    def position(self, revolutions: float) -> int:
        """True position in steps: floor(revolutions x 2^ST) mod 2^(ST+MT)."""
        return math.floor(revolutions * self.steps_per_rev) % self.modulus

    def _word(self, position: int) -> int:
        position %= self.modulus
        return gray_encode(position) if self.gray else position

    def code(self, revolutions: float) -> int:
        """The code word the rings show at this shaft angle, read cleanly."""
        return self._word(self.position(revolutions))

    def code_on_boundary(self, revolutions: float) -> int:
        """A read taken on the code boundary nearest to ``revolutions``.

        The boundary lies between positions b - 1 and b, b = round(revolutions x 2^ST); each
        ring whose bit differs between the two words is read switched or not at random.
        """
        b = round(revolutions * self.steps_per_rev)
        below, above = self._word(b - 1), self._word(b)
        differing = below ^ above
        switched = int(self._rng.integers(0, self.modulus, dtype=np.uint64))
        return below ^ (differing & switched)


class QuadratureDisc:
    """An incremental disc of ``lines_per_rev`` lines read X4 into a ``counter_bits`` counter."""

    def __init__(self, lines_per_rev: int, counter_bits: int = 32, seed: int = 0) -> None:
        if lines_per_rev < 1:
            raise ValueError(f"lines_per_rev must be >= 1, got {lines_per_rev}")
        if not 1 <= counter_bits <= 64:
            raise ValueError(f"counter_bits must be 1..64, got {counter_bits}")
        self.lines_per_rev = lines_per_rev
        self.counter_bits = counter_bits
        self.modulus = 1 << counter_bits
        self.offset = 0                 # counts, accumulated faults (negative: lost counts)
        self._rng = np.random.default_rng(seed)

    @property
    def counts_per_rev(self) -> int:
        """X4 counts per revolution: 4 x lines."""
        return 4 * self.lines_per_rev

    def edges(self, revolutions: float) -> int:
        """Edges of A and B passed since angle 0 (signed, no faults): floor(rev x 4 x lines)."""
        return math.floor(revolutions * self.counts_per_rev)

    def counter(self, revolutions: float) -> int:
        """The X4 counter register: (edges + offset) mod 2^counter_bits."""
        return (self.edges(revolutions) + self.offset) % self.modulus

    def skip(self, n: int = 1) -> None:
        """Miss ``n`` edges: the counter lags the shaft by ``n`` more counts from now on."""
        if n < 0:
            raise ValueError(f"cannot skip a negative number of counts: {n}")
        self.offset -= n

    def skip_random(self, probability: float, edges: int) -> int:
        """Miss each of ``edges`` edges with ``probability``; returns how many were missed."""
        missed = int(self._rng.binomial(edges, probability))
        self.offset -= missed
        return missed

    def states(self, revolutions: float) -> tuple[int, int]:
        """Levels (A, B) of the two channels at this angle: 00 -> 01 -> 11 -> 10 forwards."""
        return QUADRATURE_CYCLE[self.edges(revolutions) % 4]
