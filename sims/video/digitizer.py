"""The frame grabber's analog front end: composite video [V] -> 8-bit fields. No I/O.

:class:`Digitizer` consumes the signal of :class:`sims.video.composite.CompositeEncoder` (or any
composite signal at ``sim_rate_hz``) in chunks of any size (:meth:`Digitizer.feed`) and returns
the fields completed so far; partial pulses, lines and fields carry over between calls.

**Sync separation.** A comparator slices the signal at half sync amplitude (-0.15 V) with
hysteresis (it goes low below ``-0.15 - hysteresis_v`` and high above ``-0.15 +
hysteresis_v``); each edge is then placed at the -0.15 V crossing just before the comparator
switched, interpolated linearly between the two samples around it (sub-sample). Pulse width =
rising minus falling edge; the falling edge is the pulse's 0H (or H/2) instant. Widths classify
the pulse: equalising below ``(equalising_s + hsync_s) / 2``, line sync below ``2 hsync_s``,
broad from ``broad_s / 2`` to ``broad_s + hsync_s``; others are ignored (``spurious_pulses``).

**Line-locked clock.** A second-order (type-2) digital PLL updated once per line on the
falling edges that fall within +-``0.1 line`` of its prediction (line syncs, and the equalising
and broad pulses at whole lines): phase error ``e = edge - predicted``, this line's 0H
``T0 = predicted + alpha e``, period ``P += beta e``, next prediction ``T0 + P``; with
``theta = 2 pi loop_hz / line rate``: ``beta = theta**2``, ``alpha = 2 zeta theta - theta**2``
(natural frequency ``loop_hz`` = 250 Hz, damping ``zeta`` = 0.7; noise bandwidth
``B_L = pi loop_hz (zeta + 1 / (4 zeta))`` = 830 Hz; the first 32 lines after acquisition run
at 4x ``loop_hz``). Zero steady-state phase error for a constant line-rate error (a video
recorder). The sample clock is ``total_samples / P``, so exactly ``scheme.total_samples`` fall
in each line: active sample ``k`` of a line is taken at ``T0 + (first_sample_s * clock_hz + k)
* P / total_samples``, plus Gaussian jitter (``jitter_ns`` RMS), by cubic (Catmull-Rom) or
linear interpolation of the input samples. ``line_locked=False`` is a fixed-clock grabber for
comparison: each line starts on its own measured edge, the clock is the nominal one.

**Lock.** Acquisition: two line syncs one line (+-10 %) apart set the period and phase. The PLL
is *locked* after 16 consecutive edges within ``lock_tolerance_s`` (0.25 us) of the prediction
and stays so until an edge misses that tolerance. A missing edge is bridged (flywheel: the line
is sampled at its predicted 0H, not counted in ``lines_seen``); more than ``lost_lines`` (8)
missing in a row is loss of sync: back to acquisition, the field being built is dropped.

**Fields.** The first broad pulse of a vertical interval starts a field: on the line grid
(at a predicted 0H) it is field 1, half a line off it is field 2 (the half-line offset of the
vertical sync). Field 1 is the top field when ``standard.top_field_first`` (PAL), else the
bottom one. Lines are then numbered as the standard does (PAL: field 1 from line 1, field 2's
broad pulses at line 313.5) and the ``active_lines_per_field`` lines from
``standard.first_active_line`` are sampled. A field is delivered when its last active line is
sampled; a field whose vertical interval was not seen while tracking, or which loses sync
before its end, is dropped. Fields that never reached the output (while unlocked, or cut short)
are counted from the gap between delivered fields: ``round(gap / field period) - 1`` (V4L2's
sequence arithmetic).

Accuracy (PAL, 59 MHz simulation, tests/sims/test_digitizer.py): at 30 dB SNR each sync edge
is placed within 25 ns (about 5 ns RMS), the PLL's 0H within 8 ns; edges sit ``tau ln 2`` =
22 ns after the ideal 0H (the camera's filter delays sync and picture alike). The cubic
interpolation between simulation samples is within a code on average of the exact continuous
signal on random site content, but up to ~20 codes for a sample within a few ns of a sharp
site step, where the camera's filter output has a kink (half that at twice the rate).

Codes: Y = 16 + 219 v / 0.700 V rounded and saturated to 0..255 (BT.601 studio range); no
black-level clamp (the encoder has no DC offset). Times (``start_s``, ``line_0h_s``) are the
digitizer's own clock: input-sample time x (1 + ``drift_ppm`` 1e-6), whose crystal also sets
the free-running line period and the fixed clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.video.standards import (
    BT601,
    PAL,
    SQUARE_NAME,
    SamplingScheme,
    VideoStandard,
    scheme_for,
)
from sims.video.composite import BROAD, EQUALISING, SLICE_V, SYNC, WHITE_V, vertical_layout
from sims.video.fastpath import quantise_y

__all__ = ["DigitizedField", "Digitizer", "detect_pulses"]

LOCK_LINES = 16
ACQUIRE_LINES = 32
MATCH_WINDOW = 0.1        # of a line: edges this close to the prediction are the line's 0H


@dataclass
class DigitizedField:
    """One digitised field. ``y``: uint8 ``(active_lines_per_field, active_samples)``, row 0 =
    the field's first active line; ``start_s``: time of the field's first broad pulse (its
    vertical sync; field 1: line 1's 0H) [s, digitizer clock]; ``locked``: the PLL was locked
    for every row; ``lines_seen``: rows whose own line sync was detected (the rest were
    bridged); ``sequence``: fields since the first delivered one, dropped fields included;
    ``line_0h_s``: each row's 0H as the PLL placed it [s]."""

    parity: str
    y: np.ndarray
    start_s: float
    locked: bool
    lines_seen: int
    sequence: int = 0
    line_0h_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


class _Slicer:
    """Streaming sync slicer with hysteresis over a buffer the caller owns."""

    def __init__(self, threshold_v: float, hysteresis_v: float, lookback: int) -> None:
        self.threshold = np.float32(threshold_v)
        self.low_v = np.float32(threshold_v - hysteresis_v)
        self.high_v = np.float32(threshold_v + hysteresis_v)
        self.lookback = lookback
        self.low = False                  # comparator state
        self.pending: float | None = None  # falling edge awaiting its rising edge

    def scan(self, buf: np.ndarray, buf0: int, start: int) -> tuple[np.ndarray, np.ndarray]:
        """Slice ``buf[start:]`` (``buf[0]`` is absolute sample ``buf0``); return the pulses
        completed in it as (falling, rising) absolute sample positions."""
        v = buf
        lo = v[max(start - 1, 0):] < self.low_v
        hi = v[max(start - 1, 0):] > self.high_v
        if start == 0:
            lo = np.concatenate([[False], lo])
            hi = np.concatenate([[False], hi])
        base = start - 1 if start > 0 else -1
        lo_starts = np.flatnonzero(lo[1:] & ~lo[:-1]) + base + 1
        hi_starts = np.flatnonzero(hi[1:] & ~hi[:-1]) + base + 1
        idx = np.concatenate([lo_starts, hi_starts])
        lab = np.concatenate([np.ones(len(lo_starts), bool), np.zeros(len(hi_starts), bool)])
        order = np.argsort(idx, kind="stable")
        idx, lab = idx[order], lab[order]
        prev = np.concatenate([[self.low], lab[:-1]])
        keep = lab != prev
        idx, lab = idx[keep], lab[keep]
        if len(idx):
            self.low = bool(lab[-1])
        pos = self._crossings(v, idx, lab).astype(np.float64) + buf0
        falls: list[float] = []
        rises: list[float] = []
        pending = self.pending
        for p, is_fall in zip(pos.tolist(), lab.tolist(), strict=True):
            if is_fall:
                pending = p
            elif pending is not None:
                falls.append(pending)
                rises.append(p)
                pending = None
        self.pending = pending
        return np.asarray(falls), np.asarray(rises)

    def _crossings(self, v: np.ndarray, idx: np.ndarray, lab: np.ndarray) -> np.ndarray:
        """Sub-sample threshold crossing before each switch at ``idx`` (buffer indices)."""
        if len(idx) == 0:
            return np.zeros(0)
        w = self.lookback
        window = idx[:, None] + np.arange(-w, 0)[None, :]
        valid = window >= 0
        vals = v[np.clip(window, 0, None)]
        # A fall: the last sample still at or above the threshold; a rise: still at or below.
        above = np.where(lab[:, None], vals >= self.threshold, vals <= self.threshold) & valid
        found = above.any(axis=1)
        last = w - 1 - np.argmax(above[:, ::-1], axis=1)
        m = np.where(found, idx - w + last, idx - 1)
        m = np.clip(m, 0, len(v) - 2)
        v0, v1 = v[m].astype(np.float64), v[m + 1].astype(np.float64)
        step = v1 - v0
        frac = np.where(step != 0, (self.threshold - v0) / np.where(step != 0, step, 1.0), 0.5)
        return m + np.clip(frac, 0.0, 1.0)


def detect_pulses(signal: np.ndarray, sim_rate_hz: float, threshold_v: float = SLICE_V,
                  hysteresis_v: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The sync pulses of a whole signal (the digitizer's slicer, stateless): falling-edge
    times [s from the first sample] and widths [s], float64."""
    slicer = _Slicer(threshold_v, hysteresis_v, max(8, math.ceil(0.5e-6 * sim_rate_hz)))
    falls, rises = slicer.scan(np.asarray(signal, dtype=np.float32), 0, 0)
    return falls / sim_rate_hz, (rises - falls) / sim_rate_hz


@dataclass
class _Build:
    """A field being assembled."""

    field: int                      # 0 = field 1, 1 = field 2
    parity: str
    first_line: int
    start_s: float
    y: np.ndarray
    t0: np.ndarray
    queued: int = 0                 # rows whose line has passed (sampled or pending)
    filled: int = 0
    seen: int = 0
    locked: bool = True
    dead: bool = False


def _cubic(buf: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Catmull-Rom interpolation of ``buf`` at fractional indices ``pos`` (1 <= pos < n - 2)."""
    i = pos.astype(np.int64)                 # pos > 0: truncation is floor
    f = (pos - i).astype(np.float32)
    p0, p1, p2, p3 = buf[i - 1], buf[i], buf[i + 1], buf[i + 2]
    cubic = 3.0 * (p1 - p2) + p3 - p0
    square = 2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3
    return p1 + 0.5 * f * ((p2 - p0) + f * (square + f * cubic))


def _linear(buf: np.ndarray, pos: np.ndarray) -> np.ndarray:
    i = np.floor(pos).astype(np.int64)
    f = (pos - i).astype(np.float32)
    return buf[i] + f * (buf[i + 1] - buf[i])


class Digitizer:
    """A line-locked frame grabber front end for ``standard`` sampled per ``scheme``, fed the
    composite signal at ``sim_rate_hz`` (default: the encoder's default, 4 x the square-pixel
    clock). ``drift_ppm``: the grabber's crystal error; ``jitter_ns``: RMS jitter of each
    sampling instant. See the module docstring for the rest."""

    def __init__(self, standard: VideoStandard = PAL, scheme: SamplingScheme = BT601,
                 sim_rate_hz: float | None = None, drift_ppm: float = 0.0, jitter_ns: float = 0.0,
                 seed: int = 0, *, line_locked: bool = True, loop_hz: float = 250.0,
                 damping: float = 0.7, interpolation: str = "cubic",
                 hysteresis_v: float = 0.05, lock_tolerance_s: float = 0.25e-6,
                 lost_lines: int = 8) -> None:
        if interpolation not in ("cubic", "linear"):
            raise ValueError(f"interpolation {interpolation!r}: 'cubic' or 'linear'")
        self.standard = standard
        self.scheme = scheme
        self.sim_rate_hz = float(sim_rate_hz if sim_rate_hz is not None
                                 else 4.0 * scheme_for(standard, SQUARE_NAME).clock_hz)
        self.drift_ppm = drift_ppm
        self.jitter_ns = jitter_ns
        self.line_locked = line_locked
        self.layout = vertical_layout(standard)
        self._interp = _cubic if interpolation == "cubic" else _linear
        self._rng = np.random.default_rng(seed)
        self._tick = (1.0 + drift_ppm * 1e-6) / self.sim_rate_hz   # own seconds per sample
        self._p0 = standard.line_s / self._tick                      # nominal line [samples]
        self._gains = (self._loop_gains(4.0 * loop_hz, damping),
                       self._loop_gains(loop_hz, damping))
        self._win = MATCH_WINDOW * self._p0
        self._lock_tol = lock_tolerance_s / self._tick
        self._lost_lines = lost_lines
        self._widths = (0.5 * standard.equalising_s,
                        0.5 * (standard.equalising_s + standard.hsync_s),
                        2.0 * standard.hsync_s, 0.5 * standard.broad_s,
                        standard.broad_s + standard.hsync_s)
        lookback = max(8, math.ceil(0.5e-6 * self.sim_rate_hz))
        self._slicer = _Slicer(SLICE_V, hysteresis_v, lookback)
        self._lookback = lookback
        self._first_sample = scheme.first_sample_s * scheme.clock_hz
        self._k = np.arange(scheme.active_samples, dtype=np.float64)
        # Input buffer: buf[0] is absolute sample _buf0; samples before _scanned are sliced.
        self._buf = np.zeros(0, dtype=np.float32)
        self._buf0 = 0
        self._scanned = 0
        # PLL / line state.
        self._tracking = False
        self._locked = False
        self._t = 0.0               # predicted next 0H [abs samples]
        self._p = self._p0          # line period [samples]
        self._good = 0
        self._misses = 0
        self._since_acquire = 0
        self._last_sync: float | None = None
        self._line_no: int | None = None
        self._vi_ready = False
        self._since_vi = 0
        self._build: _Build | None = None
        self._pending: list[tuple[_Build, int, float, float, bool]] = []
        self._out: list[DigitizedField] = []
        self._last_start: float | None = None
        self._sequence = -1
        # Counters.
        self.fields_delivered = 0
        self.fields_dropped = 0
        self.fields_aborted = 0
        self.lock_losses = 0
        self.acquisitions = 0
        self.spurious_pulses = 0
        self.lines_bridged = 0
        self.last_lock_s: float | None = None     # when sync was last acquired [s]
        self.last_loss_s: float | None = None     # when it was last lost [s]

    def _loop_gains(self, loop_hz: float, damping: float) -> tuple[float, float]:
        if not self.line_locked:
            return 1.0, 0.0
        theta = 2.0 * math.pi * loop_hz * self.standard.line_s
        return 2.0 * damping * theta - theta * theta, theta * theta

    # -- state -------------------------------------------------------------------------------

    @property
    def locked(self) -> bool:
        """True while the PLL is locked."""
        return self._locked

    @property
    def tracking(self) -> bool:
        """True while the PLL follows the line syncs (locked or still settling)."""
        return self._tracking

    @property
    def line_period_s(self) -> float:
        """The PLL's current line period [s, digitizer clock]."""
        return self._p * self._tick

    @property
    def sample_clock_hz(self) -> float:
        """The line-locked sample clock [Hz, digitizer clock]: total_samples / line period."""
        return self.scheme.total_samples / self.line_period_s

    # -- input -------------------------------------------------------------------------------

    def feed(self, signal: np.ndarray) -> list[DigitizedField]:
        """Digitise the next chunk of the signal [V, float, 1-D]; the fields completed in it,
        oldest first."""
        chunk = np.asarray(signal, dtype=np.float32).reshape(-1)
        start = self._scanned - self._buf0
        self._buf = np.concatenate([self._buf, chunk]) if len(self._buf) else chunk.copy()
        end = self._buf0 + len(self._buf)
        falls, rises = self._slicer.scan(self._buf, self._buf0, start)
        self._scanned = end
        for fall, rise in zip(falls.tolist(), rises.tolist(), strict=True):
            self._pulse(fall, (rise - fall) * self._tick)
        # No edge can still appear before the horizon: bridge missing lines up to it.
        horizon = end - self._lookback - 2
        if self._slicer.pending is not None:
            horizon = min(horizon, self._slicer.pending - 1)
        while self._tracking and self._t + self._win < horizon:
            self._coast()
        self._sample_ready(end)
        self._trim(end)
        out, self._out = self._out, []
        return out

    def _classify(self, width_s: float) -> str | None:
        eq_lo, eq_hi, sync_hi, broad_lo, broad_hi = self._widths
        if eq_lo <= width_s < eq_hi:
            return EQUALISING
        if eq_hi <= width_s < sync_hi:
            return SYNC
        if broad_lo <= width_s < broad_hi:
            return BROAD
        return None

    def _pulse(self, fall: float, width_s: float) -> None:
        kind = self._classify(width_s)
        if kind is None:
            self.spurious_pulses += 1
            return
        if self._tracking:
            while self._tracking and fall > self._t + self._win:
                self._coast()
        if not self._tracking:
            self._search(fall, kind)
            return
        d = fall - self._t
        if abs(d) <= self._win:
            if kind == BROAD and self._vi_ready:
                self._start_field(0, fall)
                self._line_no = round(self.layout.broad_start_line(0))
            self._edge(fall)
        elif abs(d + 0.5 * self._p) <= self._win:
            if kind == BROAD and self._vi_ready:
                self._start_field(1, fall)
                self._line_no = round(self.layout.broad_start_line(1) + 0.5)
        else:
            self.spurious_pulses += 1

    def _search(self, fall: float, kind: str) -> None:
        if kind != SYNC:
            self._last_sync = None
            return
        last, self._last_sync = self._last_sync, fall
        if last is None or not 0.9 * self._p0 < fall - last < 1.1 * self._p0:
            return
        self._tracking, self._locked = True, False
        self._p = fall - last if self.line_locked else self._p0
        self._t = fall + self._p
        self._good = self._misses = self._since_acquire = 0
        self._line_no, self._vi_ready, self._since_vi = None, True, 0
        self.acquisitions += 1
        self.last_lock_s = fall * self._tick

    # -- PLL -----------------------------------------------------------------------------------

    def _edge(self, fall: float) -> None:
        """A matched 0H edge: update the loop and emit the line."""
        e = fall - self._t
        alpha, beta = self._gains[0 if self._since_acquire < ACQUIRE_LINES else 1]
        self._since_acquire += 1
        t0 = self._t + alpha * e
        self._p += beta * e
        self._t = t0 + self._p
        self._misses = 0
        if abs(e) < self._lock_tol:
            self._good += 1
            if self._good >= LOCK_LINES:
                self._locked = True
        else:
            self._good = 0
            self._locked = False
        self._line(t0, True)

    def _coast(self) -> None:
        """No edge where one was due: bridge the line at its prediction (flywheel)."""
        self._misses += 1
        if self._misses > self._lost_lines:
            self._lose()
            return
        t0 = self._t
        self._t = t0 + self._p
        self.lines_bridged += 1
        self._line(t0, False)

    def _lose(self) -> None:
        self.last_loss_s = self._t * self._tick
        self._tracking = self._locked = False
        self._good = 0
        self._line_no = None
        self._last_sync = None
        self.lock_losses += 1
        self._abort_incomplete()

    # -- lines and fields ----------------------------------------------------------------------

    def _line(self, t0: float, seen: bool) -> None:
        number = self._line_no
        self._since_vi += 1
        if self._since_vi > 2 * self.layout.pulses + 10:
            self._vi_ready = True
        if number is None:
            return
        build = self._build
        if build is not None:
            row = number - build.first_line
            if 0 <= row < self.standard.active_lines_per_field:
                self._pending.append((build, row, t0, self._p, seen))
                build.queued += 1
                if not self._locked:
                    build.locked = False
        self._line_no = number % self.standard.lines + 1

    def _start_field(self, index: int, fall: float) -> None:
        self._abort_incomplete()
        first_is_top = self.standard.top_field_first
        parity = "top" if (index == 0) == first_is_top else "bottom"
        rows = self.standard.active_lines_per_field
        self._build = _Build(index, parity, self.standard.first_active_line[index],
                             fall * self._tick,
                             np.zeros((rows, self.scheme.active_samples), dtype=np.uint8),
                             np.zeros(rows), locked=self._locked)
        self._vi_ready, self._since_vi = False, 0

    def _abort_incomplete(self) -> None:
        """Leave the field being built: dropped unless all its lines have already passed
        (then its queued rows still complete it)."""
        build, self._build = self._build, None
        if build is not None and not build.dead and \
                build.queued < self.standard.active_lines_per_field:
            build.dead = True
            self.fields_aborted += 1

    def _sample_ready(self, end: int) -> None:
        """Sample every pending line whose samples are all in the buffer."""
        if not self._pending:
            return
        span = (self._first_sample + self.scheme.active_samples) / self.scheme.total_samples
        margin = 3.0 + 6.0 * self.jitter_ns * 1e-9 * self.sim_rate_hz
        ready = [p for p in self._pending if p[2] + span * p[3] + margin < end]
        if not ready:
            return
        self._pending = [p for p in self._pending if p[2] + span * p[3] + margin >= end]
        ready = [p for p in ready if not p[0].dead]
        if not ready:
            return
        t0 = np.array([p[2] for p in ready])
        period = np.array([p[3] for p in ready])
        step = period / self.scheme.total_samples
        pos = t0[:, None] + (self._first_sample + self._k)[None, :] * step[:, None]
        if self.jitter_ns > 0:
            pos += self._rng.standard_normal(pos.shape) * (self.jitter_ns * 1e-9 *
                                                           self.sim_rate_hz)
        pos -= self._buf0
        np.clip(pos, 1.0, len(self._buf) - 2.000001, out=pos)
        volts = self._interp(self._buf, pos)
        codes = quantise_y(volts * np.float32(1.0 / WHITE_V))
        for k, (build, row, t, _, seen) in enumerate(ready):
            build.y[row] = codes[k]
            build.t0[row] = t * self._tick
            build.filled += 1
            build.seen += seen
            if build.filled == self.standard.active_lines_per_field and not build.dead:
                self._deliver(build)

    def _deliver(self, build: _Build) -> None:
        build.dead = True            # no further rows
        if self._build is build:
            self._build = None
        if self._last_start is None:
            self._sequence = 0
        else:
            field_s = self.standard.field_s * (1.0 + self.drift_ppm * 1e-6)
            gap = max(1, round((build.start_s - self._last_start) / field_s))
            self.fields_dropped += gap - 1
            self._sequence += gap
        self._last_start = build.start_s
        self.fields_delivered += 1
        self._out.append(DigitizedField(build.parity, build.y, build.start_s, build.locked,
                                        build.seen, self._sequence, build.t0))

    def _trim(self, end: int) -> None:
        keep = end - self._lookback - 4
        if self._pending:
            keep = min(keep, math.floor(min(p[2] for p in self._pending)) - 4)
        if self._tracking:
            keep = min(keep, math.floor(self._t - self._win) - 4)
        keep = max(keep, self._buf0)
        if keep > self._buf0:
            self._buf = self._buf[keep - self._buf0:]
            self._buf0 = keep
