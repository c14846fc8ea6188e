"""Rejecting erroneous range readings (chapter 8.2: "recognize and reject erroneous readings").

A reading is rejected when it is not finite (REP 117 -inf / +inf / NaN), outside the
sensor's [min_range, max_range], or an isolated outlier: farther than ``tolerance_m`` plus
``tolerance_rel`` times the median from the median of the last ``window`` readings of the
same sensor. Accepted readings are passed on with the window's median as a smoothed value.
Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str          # "ok", "not_finite", "out_of_range", "outlier", "warming_up"
    median_m: float      # median of the window including this reading (NaN if empty)


@dataclass
class RangeFilter:
    """Median-window outlier rejection for one sensor's range stream."""

    window: int = 5
    tolerance_m: float = 0.10
    tolerance_rel: float = 0.10
    _history: deque[float] = field(default_factory=deque)

    def __post_init__(self) -> None:
        if self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"window must be odd and >= 3, got {self.window}")

    def update(self, range_m: float, min_range: float, max_range: float) -> Verdict:
        if not math.isfinite(range_m):
            return Verdict(False, "not_finite", self._median())
        if not min_range <= range_m <= max_range:
            return Verdict(False, "out_of_range", self._median())
        self._history.append(range_m)
        while len(self._history) > self.window:
            self._history.popleft()
        median = self._median()
        if len(self._history) < self.window // 2 + 1:
            return Verdict(False, "warming_up", median)
        if abs(range_m - median) > self.tolerance_m + self.tolerance_rel * median:
            return Verdict(False, "outlier", median)
        return Verdict(True, "ok", median)

    def _median(self) -> float:
        return statistics.median(self._history) if self._history else math.nan
