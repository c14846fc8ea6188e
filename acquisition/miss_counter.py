"""Readings a periodic device should have delivered and did not, from arrival times alone.

A device that measures every ``period_s`` delivers one reading a period. A gap of more than
1.5 periods between two arrivals counts ``round(gap / period) - 1`` misses. But a reading
that arrives late is not lost: a host that woke late, a USB adapter that batched frames, a
GIL held by another thread delay one arrival and the next ones come early to catch up. So a
late gap opens a *span* that follows the next arrivals: the misses it counts are those of
the span as a whole, ``round(span / period) - gaps``, so a late reading followed by an early
one (31 ms, then 9 ms at 20 ms) counts none, a real loss (40 ms, then 20 ms) counts one, and a
stall whose readings come in a burst after it counts none once the burst is in. The span
closes when it counts no miss and a gap is not late again, or after ``SPAN_GAPS`` gaps plus
two for each miss its first gap counted (a burst takes one gap per reading held back). A gap
longer than ``outage_s`` is an outage: its misses are gone and never paid back.

Decided here (the reference is silent): misses are judged against the period the config
implies, so a device a few per cent slower than its datasheet rate counts a miss now and
then over long spans; the span is short (``SPAN_GAPS`` beyond a burst) to keep that error
under half a period.
"""

from __future__ import annotations

SPAN_GAPS = 8        # a late gap's span follows this many gaps (+ 2 a miss it counted)
LATE_FACTOR = 1.5    # a gap over this many periods counts misses


class MissCounter:
    """Counts misses of one periodic stream from its arrival times [ns]."""

    def __init__(self, period_s: float, outage_s: float) -> None:
        self.period_ns = period_s * 1e9
        self.outage_ns = outage_s * 1e9
        self.missed = 0
        self._last_ns: int | None = None
        self._span_start_ns = 0      # the arrival before the span's first (late) gap
        self._span_gaps = 0          # gaps in the open span; 0: none open
        self._span_counted = 0       # misses the open span counts now
        self._span_limit = 0         # gaps after which the open span closes

    def arrival(self, now_ns: int) -> None:
        """A reading arrived at ``now_ns`` (monotonic clock)."""
        previous, self._last_ns = self._last_ns, now_ns
        if previous is None or self.period_ns <= 0:
            return
        gap = now_ns - previous
        if gap > self.outage_ns:
            self.missed += max(0, round(gap / self.period_ns) - 1)
            self._span_gaps = 0          # an outage's misses are final
            return
        if self._span_gaps:
            self._span_gaps += 1
            implied = max(0, round((now_ns - self._span_start_ns) / self.period_ns)
                          - self._span_gaps)
            self.missed += implied - self._span_counted
            self._span_counted = implied
            if self._span_gaps >= self._span_limit or (implied == 0 and gap <= LATE_FACTOR
                                                * self.period_ns):
                self._span_gaps = 0
            return
        if gap > LATE_FACTOR * self.period_ns:
            counted = max(0, round(gap / self.period_ns) - 1)
            self.missed += counted
            self._span_start_ns, self._span_gaps, self._span_counted = previous, 1, counted
            self._span_limit = SPAN_GAPS + 2 * counted
