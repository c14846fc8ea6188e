"""Sharp GP2Y0A analog triangulation rangers: output curves, distance from volts, fold-back
and the sample-and-hold update cycle. No I/O.

A GP2Y0A is a PSD triangulation head with its own pulsed emitter and synchronous detection;
it outputs one voltage that falls with distance (about 1/d). Typical curves are the
datasheet's (``psd-adc.md`` section 2); distances between table points are interpolated
linearly in log(d)-log(V), where the curve is close to a straight line (the power-law fits
``d = a V^-b`` are straight lines there too).

**Fold-back.** Below the minimum range the curve turns over: the voltage peaks (A21 near
8 cm / 3.2 V, A02 near 15 cm / 2.8 V) and falls again as the object comes closer, so a very
close object reads like a far one. What the driver can tell: a voltage above the curve's value
at ``min_range`` means closer than ``min_range`` for certain (TOO_NEAR). Below that, the
voltage alone is ambiguous. :class:`FoldbackLatch` keeps reporting TOO_NEAR after a too-near
stretch until the voltage drops below the value at ``release_factor * min_range`` (1.5 by
default): an object that came closer (into the fold-back) keeps reading TOO_NEAR, one that
backs away reads TOO_NEAR a little longer than needed, the safe side for obstacle avoidance.
An object already closer than about half the minimum range when the sensor starts, or one
that crosses the near zone between two updates, is not detected: that is the sensor's own
ambiguity, and the cure is mounting (the sensor ``min_range`` behind the robot's skin).

**Update cycle.** The output is updated every 38.3 +- 9.6 ms and held in between; a faster
ADC sees plateaus with a glitch at each change. :class:`UpdateDetector` turns ADC samples into
one value per sensor update: a change is confirmed when ``confirm`` consecutive samples agree
with each other and differ from the held level by more than ``threshold_v`` (a lone deviating
sample is a transition glitch, counted and dropped). An update whose new value equals the old
one within the threshold cannot be seen; when no change has been seen for ``1.5`` periods
the detector infers the update at the last one plus the estimated period (the sensor does
update on that clock) and counts it as inferred; an output steady since start is placed on
that clock from the first sample.

Decision: a reading's stamp is the output change minus half an update period, the middle of
the measuring cycle that produced it (Sharp's timing chart shows the output updated at the end
of each measuring cycle).
"""

from __future__ import annotations

import bisect
import math
import statistics
from dataclasses import dataclass

from drivers.reading import RangeStatus


@dataclass(frozen=True)
class SharpModel:
    """One sensor type: its curve (distance [m], volts) ascending in distance, its range and
    the fold-back peak."""

    name: str
    curve: tuple[tuple[float, float], ...]
    min_range_m: float
    max_range_m: float
    peak_m: float
    peak_v: float
    fit_a_cm: float        # d[cm] = a * V^-b, the library fit (for reference and tests)
    fit_b: float
    field_of_view_deg: float
    update_period_s: float = 0.0383
    update_tolerance_s: float = 0.0096
    noise_rel: float = 0.015   # relative output noise per update (Webots model)


def _table(points_cm_v: str) -> tuple[tuple[float, float], ...]:
    pairs = []
    for item in points_cm_v.split(","):
        volts, cm = item.strip().split("@")
        pairs.append((float(cm) / 100.0, float(volts)))
    return tuple(pairs)


GP2Y0A21 = SharpModel(
    "GP2Y0A21",
    _table("2.6@10, 2.1@12, 1.85@14, 1.65@15, 1.5@18, 1.39@20, 1.15@25, 0.98@30, 0.85@35, "
           "0.75@40, 0.67@45, 0.61@50, 0.59@55, 0.55@60, 0.5@65, 0.48@70, 0.45@75, 0.42@80"),
    min_range_m=0.10, max_range_m=0.80, peak_m=0.08, peak_v=3.2,
    fit_a_cm=29.988, fit_b=1.173, field_of_view_deg=5.0)

GP2Y0A02 = SharpModel(
    "GP2Y0A02",
    _table("2.8@15, 2.5@20, 2.0@30, 1.55@40, 1.24@50, 1.05@60, 0.905@70, 0.82@80, 0.7@90, "
           "0.66@100, 0.6@110, 0.55@120, 0.5@130, 0.455@140, 0.435@150"),
    min_range_m=0.20, max_range_m=1.50, peak_m=0.15, peak_v=2.8,
    fit_a_cm=60.374, fit_b=1.16, field_of_view_deg=5.0)

MODELS = {"GP2Y0A21": GP2Y0A21, "GP2Y0A02": GP2Y0A02}

FOLD_FLOOR_V = 0.3   # twin model: the fold-back branch falls linearly to this at contact
# A powered GP2Y0A never outputs less than about 0.2 V (its far-end floor); below this the
# line is floating or the sensor unpowered: INVALID, never a range.
NO_OUTPUT_V = 0.1
MAX_SLACK_NS = 10_000_000   # timing slack of a seen change: one sample, at most 10 ms


class SharpCurve:
    """Monotonic distance <-> volts over ``[first table distance, max range]``, log-log
    interpolated (and extrapolated along the end segments)."""

    def __init__(self, points: tuple[tuple[float, float], ...]) -> None:
        if len(points) < 2:
            raise ValueError("a curve needs at least two points")
        points = tuple(sorted(points))
        for (d0, v0), (d1, v1) in zip(points, points[1:], strict=False):
            if not (d1 > d0 > 0 and v0 > v1 > 0):
                raise ValueError("a curve must fall strictly with distance (distance m, volts) "
                                 f"pairs, got ({d0}, {v0}) then ({d1}, {v1})")
        self.points = points
        self._log_d = [math.log(d) for d, _ in points]
        self._log_v_desc = [math.log(v) for _, v in points]      # falling
        self._log_v_asc = self._log_v_desc[::-1]
        self._log_d_desc = self._log_d[::-1]

    @staticmethod
    def _interp(x: float, xs: list[float], ys: list[float]) -> float:
        i = bisect.bisect_left(xs, x)
        i = min(max(i, 1), len(xs) - 1)
        x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
        return y0 + (y1 - y0) * (x - x0) / (x1 - x0)

    def volts(self, distance_m: float) -> float:
        return math.exp(self._interp(math.log(distance_m), self._log_d, self._log_v_desc))

    def distance(self, volts: float) -> float:
        return math.exp(self._interp(math.log(volts), self._log_v_asc, self._log_d_desc))


def model_voltage(model: SharpModel, curve: SharpCurve, distance_m: float) -> float:
    """The sensor's noiseless output at ``distance_m`` including the fold-back (twin side):
    the curve down to the peak, then a straight line from the peak to ``FOLD_FLOOR_V`` at 0."""
    if distance_m >= model.peak_m:
        first_d, first_v = curve.points[0]
        if distance_m >= first_d:
            return curve.volts(distance_m)
        # between the peak and the first table point: straight line in log-log
        t = math.log(distance_m / model.peak_m) / math.log(first_d / model.peak_m)
        return math.exp(math.log(model.peak_v) + t * (math.log(first_v) - math.log(model.peak_v)))
    return FOLD_FLOOR_V + (model.peak_v - FOLD_FLOOR_V) * max(distance_m, 0.0) / model.peak_m


@dataclass(frozen=True)
class IrRange:
    """The driver's interpretation of one update: REP 117 encoded range and its status."""

    range_m: float
    status: RangeStatus


class FoldbackLatch:
    """Voltage -> range with the too-near latch (see the module docstring)."""

    def __init__(self, model: SharpModel, curve: SharpCurve, release_factor: float = 1.5,
                 overrange_v: float | None = None) -> None:
        self.model = model
        self.curve = curve
        self.near_v = curve.volts(model.min_range_m)
        self.far_v = curve.volts(model.max_range_m)
        self.release_v = curve.volts(model.min_range_m * release_factor)
        # A voltage well above the peak is no sensor output: a short or a wiring fault.
        self.overrange_v = overrange_v if overrange_v is not None else model.peak_v * 1.15
        self.latched = False

    def interpret(self, volts: float) -> IrRange:
        if volts > self.overrange_v or volts < NO_OUTPUT_V:
            self.latched = False
            return IrRange(math.nan, RangeStatus.INVALID)
        if volts > self.near_v:
            self.latched = True
            return IrRange(-math.inf, RangeStatus.TOO_NEAR)
        if self.latched and volts > self.release_v:
            return IrRange(-math.inf, RangeStatus.TOO_NEAR)
        self.latched = False
        if volts < self.far_v:
            return IrRange(math.inf, RangeStatus.NO_RETURN)
        return IrRange(self.curve.distance(volts), RangeStatus.GOOD)


@dataclass(frozen=True)
class SensorUpdate:
    """One output update of the sensor as seen through the ADC."""

    volts: float
    change_mono_ns: int     # when the output changed (or was inferred to update)
    inferred: bool          # no visible change: placed on the sensor's update clock


class UpdateDetector:
    """ADC samples of a sample-and-hold output -> one :class:`SensorUpdate` per update.

    Guarantees: updates come out in time order, never closer together than the sensor's
    shortest period (``period - tolerance``, less one sample of timing slack); a change seen
    sooner than that after the last update is not a sensor update (noise, or an inferred
    update that was placed early): the level follows it, it is counted as ``early`` and
    nothing is published. The unit's period is measured only between two seen changes.
    """

    def __init__(self, period_s: float, tolerance_s: float, threshold_v: float,
                 confirm: int = 2) -> None:
        self.nominal_ns = int(period_s * 1e9)
        self.min_ns = int((period_s - tolerance_s) * 1e9)
        self.max_ns = int((period_s + tolerance_s) * 1e9)
        self.threshold_v = threshold_v
        self.confirm = max(1, confirm)
        self.level: float | None = None
        self.last_update_ns: int | None = None
        self._last_inferred = False
        self._last_seen_ns: int | None = None     # last change actually seen
        self._first_ns: int | None = None
        self._previous_ns: int | None = None
        self._sample_ns = 0                       # typical sample spacing
        self._candidate: list[tuple[float, int]] = []
        self._candidate_start_ns = 0
        self._intervals: list[int] = []
        self.glitches = 0
        self.detected = 0
        self.inferred = 0
        self.early = 0

    @property
    def period_ns(self) -> int:
        """The unit's own period, from the mean of recent intervals between seen changes
        (the nominal period until three are known). The mean, not the median: each interval
        is quantised to the sample spacing, and only the mean of those converges."""
        if len(self._intervals) < 3:
            return self.nominal_ns
        return int(statistics.fmean(self._intervals))

    def reset(self) -> None:
        """Forget the level and phase (after a reconnect or a saturated stretch); the period
        measured so far is kept: it is the unit's."""
        self.level = None
        self.last_update_ns = None
        self._last_seen_ns = None
        self._first_ns = None
        self._previous_ns = None
        self._candidate.clear()

    def feed(self, volts: float, mono_ns: int) -> list[SensorUpdate]:
        out: list[SensorUpdate] = []
        previous = self._previous_ns
        self._previous_ns = mono_ns
        if previous is not None and mono_ns > previous:
            gap = mono_ns - previous
            self._sample_ns = gap if not self._sample_ns else (7 * self._sample_ns + gap) // 8
        if self.level is None:
            # First sample after start: the level is known, the update phase is not.
            self.level = volts
            self._first_ns = mono_ns
            return out
        if abs(volts - self.level) <= self.threshold_v:
            if self._candidate:
                self.glitches += 1          # a lone excursion and back: a transition glitch
                self._candidate.clear()
            out.extend(self._infer(mono_ns))
            return out
        if not self._candidate:
            # the change happened between the previous sample and this one
            start = mono_ns if previous is None else (previous + mono_ns) // 2
            self._candidate_start_ns = start
        self._candidate.append((volts, mono_ns))
        recent = [v for v, _ in self._candidate[-self.confirm:]]
        if len(recent) == self.confirm and max(recent) - min(recent) <= self.threshold_v:
            if len(self._candidate) > self.confirm:
                self.glitches += 1
            value = statistics.median(recent)
            change = self._candidate_start_ns
            self._candidate.clear()
            out.extend(self._infer(change))
            self._seen(value, change, out)
        return out

    def _seen(self, value: float, change_ns: int, out: list[SensorUpdate]) -> None:
        slack = min(self._sample_ns, MAX_SLACK_NS)   # a change is placed within one sample
        last = self.last_update_ns
        if last is not None and change_ns - last < self.min_ns - slack:
            # Too soon for a sensor update. After an inferred update, the inference was
            # early: re-phase on this change. After a seen one, it is noise: follow the level.
            self.early += 1
            self.level = value
            if self._last_inferred:
                self.last_update_ns = change_ns
                self._last_seen_ns = change_ns
            return
        if self._last_seen_ns is not None:
            interval = change_ns - self._last_seen_ns
            if self.min_ns - slack <= interval <= self.max_ns + slack:
                self._intervals.append(interval)
                del self._intervals[:-32]
        self._last_seen_ns = change_ns
        self._commit(value, change_ns, inferred=False, out=out)

    def _infer(self, now_ns: int) -> list[SensorUpdate]:
        """Updates that must have happened (unseen) before ``now_ns``."""
        out: list[SensorUpdate] = []
        if self.level is None:
            return out
        period = self.period_ns
        if self.last_update_ns is None:
            # No change seen since start (a steady output): the phase is unknown, so the
            # updates are placed on the sensor's clock from the first sample.
            if self._first_ns is None or now_ns - self._first_ns <= period + period // 2:
                return out
            self.last_update_ns = self._first_ns
        while now_ns - self.last_update_ns > period + period // 2:
            self._commit(self.level, self.last_update_ns + period, inferred=True, out=out)
        return out

    def _commit(self, value: float, change_ns: int, inferred: bool,
                out: list[SensorUpdate]) -> None:
        self.level = value
        self.last_update_ns = change_ns
        self._last_inferred = inferred
        if inferred:
            self.inferred += 1
        else:
            self.detected += 1
        out.append(SensorUpdate(value, change_ns, inferred))
