"""The analog camera's output stage: photo-site luma -> CCIR composite video [V]. No I/O.

A monochrome CCIR camera (the chapter's case, design decision): :class:`CompositeEncoder`
turns one frame of photo-site luma (float ``(active_lines_per_frame, sites_h)``, 1.0 = white;
row ``r`` belongs to field ``r % 2``, top field = even rows) into the composite signal of all
``standard.lines`` lines, sampled at ``sim_rate_hz``. Time 0 is line 1's 0H of field 1 of the
first frame; frames follow each other without a gap, so the returned arrays concatenate into
one signal.

Signal (625/50 numbering; 525/60 the same with its own pulse counts)::

    line      0H   sync  back porch   active picture            front porch
    normal    |-0.3 V 4.7 us| 0 V 5.8 us | site staircase 52 us      | 0 V 1.5 us |
    equalising: -0.3 V for 2.35 us at 0H and at H/2    broad: -0.3 V for 27.3 us at 0H and H/2

Vertical interval in half lines ``h`` (``h = 0`` is line 1's 0H, half line ``h`` starts
``h * line_s / 2`` later): field 1's 5 broad pulses start at ``h = 0`` (lines 1 - 3a), preceded
by 5 equalising pulses (623b - 625) and followed by 5 (3b - 5); field 2 is the same pattern
312.5 lines later (pre-equalising 311 - 313a, broad 313b - 315, post-equalising 316 - 318a).
Every other half line carries no pulse except the line sync at each 0H. 525/60: 6 + 6 + 6
pulses, field 1's broad pulses on lines 4 - 6. Active lines: ``standard.first_active_line``
(PAL 23 and 336, 288 each); the two half lines of 625 are kept: line 23 carries video only in
its second half (from H/2), line 623 only up to ``H/2 - front_porch_s`` (its second half holds
the first pre-equalising pulse).

Active video: site ``j`` of a line is held during
``[active_start_s + j * active_s / sites_h, .. + (j + 1) * ..)`` after 0H (the design's
photo-site staircase); levels clipped to [0, 1.1] of white, i.e. black 0 V up to a super-white
of **+0.770 V** (110 %) before the camera's output filter. The whole signal (sync included)
then passes the camera's first-order low-pass (``bandwidth_hz``, -3 dB; 5 MHz: tau = 31.8 ns,
10-90 % rise 70 ns; the half-amplitude point of every edge, sync and video alike, is delayed by
``tau ln 2`` = 22 ns). Discretisation, exact at the sample instants: the filter is the
recursion ``y[n] = a y[n-1] + (1 - a) x[n]``, ``a = exp(-2 pi B / fs)``, where ``x[n]`` is the
piecewise-constant input over the sample interval ``(t - 1/fs, t]`` weighted as the filter's
exponential memory weighs it (an edge inside the interval counts exactly, not by its share of
the interval), run as a causal FIR truncated where ``a**m < 1e-6``, its history carried across
calls. Between samples the signal is known only by interpolation (the digitizer's).

Noise: white Gaussian noise is added at the filter's input and scaled so that the RMS at the
output is ``0.700 V / 10 ** (snr_db / 20)`` (peak-to-peak luma over RMS noise); its spectrum is
the camera's low-pass, so it does not depend on the simulation rate.

A video recorder's line rate: ``line_rate_error_ppm`` (+1000 = lines 0.1 % shorter) runs
the source's clock fast against the simulation's sample clock, so lines no longer fall on a
whole number of samples and each line's sub-sample phase differs (slower: the sample grid is
recomputed every frame).

Default simulation rate: 4 x the standard's square-pixel clock (PAL 59 MHz = 3776 samples per
line, NTSC 49.09 MHz = 3120): a whole number of samples per line (the frame grid is computed
once), 4 samples per square pixel and 5 per photo site, 12x the camera's bandwidth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.video.standards import PAL, SQUARE_NAME, VideoStandard, scheme_for

__all__ = [
    "BLACK_V",
    "BROAD",
    "EQUALISING",
    "SYNC",
    "SLICE_V",
    "SUPER_WHITE",
    "SYNC_V",
    "WHITE_V",
    "CompositeEncoder",
    "VerticalLayout",
    "first_order_kernel",
    "vertical_layout",
]

SYNC_V = -0.300
BLACK_V = 0.0
WHITE_V = 0.700
SUPER_WHITE = 1.1            # relative: +0.770 V, the camera's white clip
SLICE_V = SYNC_V / 2.0       # half sync amplitude, where a digitizer slices sync

BROAD, EQUALISING, SYNC = "broad", "equalising", "sync"


@dataclass(frozen=True)
class VerticalLayout:
    """Where the pulses of one standard sit, by half line ``h`` (0 = line 1's 0H,
    ``2 * lines`` half lines per frame).

    ``pulses``: pulses per group (pre-equalising, broad, post-equalising); ``broad_start``: the
    half line of the first broad pulse of field 1 and of field 2; ``half_first_line``: field
    1's first active line carries video only in its second half (625's line 23)."""

    lines: int
    pulses: int
    broad_start: tuple[int, int]
    half_first_line: bool

    def pulse(self, h: int) -> str | None:
        """The pulse starting at half line ``h``: ``"broad"``, ``"equalising"``, ``"sync"``
        (a line sync, even ``h`` only) or None."""
        half_lines = 2 * self.lines
        h %= half_lines
        for start in self.broad_start:
            offset = (h - start) % half_lines
            if offset < self.pulses:
                return BROAD
            if offset < 2 * self.pulses or offset >= half_lines - self.pulses:
                return EQUALISING
        return SYNC if h % 2 == 0 else None

    def broad_start_line(self, field: int) -> float:
        """The (1-based, fractional) line number where field ``field`` (0 = field 1) begins:
        its first broad pulse. PAL: 1.0 and 313.5."""
        return 1.0 + self.broad_start[field] / 2.0


def vertical_layout(standard: VideoStandard) -> VerticalLayout:
    """The vertical-interval layout of ``standard`` (625 or 525 lines)."""
    if standard.lines == 625:
        return VerticalLayout(625, 5, (0, 625), True)
    if standard.lines == 525:
        return VerticalLayout(525, 6, (6, 6 + 525), False)
    raise ValueError(f"no vertical-interval layout for {standard.lines} lines")


def first_order_kernel(bandwidth_hz: float, sim_rate_hz: float,
                       tolerance: float = 1e-6) -> tuple[float, np.ndarray]:
    """``(a, h)`` of the discrete first-order low-pass: ``a = exp(-2 pi B / fs)`` and its
    impulse response ``h[m] = (1 - a) a**m`` (float64), truncated where ``a**m < tolerance``."""
    if not 0 < bandwidth_hz < sim_rate_hz / 2:
        raise ValueError(f"bandwidth {bandwidth_hz} Hz outside (0, fs/2 = {sim_rate_hz / 2})")
    a = math.exp(-2.0 * math.pi * bandwidth_hz / sim_rate_hz)
    taps = max(1, math.ceil(math.log(tolerance) / math.log(a)))
    return a, (1.0 - a) * a ** np.arange(taps, dtype=np.float64)


_GAUSS: list[np.ndarray] = []


def _gaussian_table() -> np.ndarray:
    """65 536 standard-normal quantiles at (k + 1/2) / 65 536, rescaled to unit variance:
    Gaussian noise by table lookup of uniform 16-bit integers (4x faster than numpy's
    normal generator; tails end at +-4.3 sigma)."""
    if not _GAUSS:
        z = np.linspace(-6.0, 6.0, 24001)
        cdf = 0.5 * (1.0 + np.array([math.erf(v / math.sqrt(2.0)) for v in z]))
        table = np.interp((np.arange(65536) + 0.5) / 65536.0, cdf, z)
        _GAUSS.append((table / table.std()).astype(np.float32))
    return _GAUSS[0]


class _Fir:
    """A causal FIR over a sample stream, history carried across calls (cv2 row filter)."""

    _ROW = 16384

    def __init__(self, h: np.ndarray) -> None:
        self._kernel = np.ascontiguousarray(h[::-1], dtype=np.float32)
        self._history = np.zeros(len(h) - 1, dtype=np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        n, keep = len(x), len(self._history)
        if n == 0:
            return np.zeros(0, dtype=np.float32)
        rows = -(-n // self._ROW)
        ext = np.zeros(keep + rows * self._ROW, dtype=np.float32)
        ext[:keep] = self._history
        ext[keep:keep + n] = x
        self._history = ext[n:n + keep].copy()
        width = self._ROW + keep
        view = np.lib.stride_tricks.as_strided(ext, (rows, width), (4 * self._ROW, 4))
        y = cv2.filter2D(np.ascontiguousarray(view), cv2.CV_32F, self._kernel[None, :],
                         anchor=(keep, 0), borderType=cv2.BORDER_CONSTANT)
        return y[:, keep:].reshape(-1)[:n]


def _exp_weight(p: float, q: float, end: float, lam: float) -> float:
    """Weight of an input held over ``[p, q]`` inside the sample interval ``(end - 1, end]``
    in the filter's exact response at ``end``, relative to the whole interval (= 1)."""
    return (math.exp(-lam * (end - q)) - math.exp(-lam * (end - p))) / -math.expm1(-lam)


def _add_box(row: np.ndarray, u0: float, u1: float, level: float, lam: float) -> None:
    """Add ``level`` held over ``[u0, u1)`` (coordinates in samples; sample ``i`` covers
    ``(i - 1, i]``) to ``row``, weighting partly covered samples so that the first-order
    filter with ``a = exp(-lam)`` responds exactly as to the continuous input."""
    n = len(row)
    if u1 <= u0 or u1 <= -1 or u0 >= n:
        return
    first, last = math.floor(u0) + 1, math.ceil(u1)
    if first == last:
        if 0 <= first < n:
            row[first] += level * _exp_weight(u0, u1, first, lam)
        return
    if 0 <= first < n:
        row[first] += level * _exp_weight(u0, first, first, lam)
    lo, hi = max(first + 1, 0), min(last, n)
    if lo < hi:
        row[lo:hi] += level
    if 0 <= last < n:
        row[last] += level * _exp_weight(last - 1, u1, last, lam)


@dataclass(frozen=True)
class _Line:
    """One line of the frame: its pulses ``(start, end)`` [s after 0H] and, if active, the
    frame row it carries and the video window [s after 0H]."""

    pulses: tuple[tuple[float, float], ...]
    row: int | None
    window: tuple[float, float]


def _frame_lines(standard: VideoStandard, layout: VerticalLayout) -> list[_Line]:
    half = standard.line_s / 2.0
    widths = {SYNC: standard.hsync_s, EQUALISING: standard.equalising_s,
              BROAD: standard.broad_s}
    first_parity = 0 if standard.top_field_first else 1
    rows: dict[int, int] = {}
    for field, first_line in enumerate(standard.first_active_line):
        parity = first_parity if field == 0 else 1 - first_parity
        for k in range(standard.active_lines_per_field):
            rows[first_line + k] = 2 * k + parity
    lines = []
    for index in range(standard.lines):
        number = index + 1
        pulses = []
        for slot in (0, 1):
            kind = layout.pulse(2 * index + slot)
            if kind is not None:
                pulses.append((slot * half, slot * half + widths[kind]))
        lo = standard.active_start_s
        hi = standard.active_start_s + standard.active_s
        if layout.pulse(2 * index + 1) is not None:
            hi = min(hi, half - standard.front_porch_s)
        if layout.half_first_line and number == standard.first_active_line[0]:
            lo = max(lo, half)
        lines.append(_Line(tuple(pulses), rows.get(number), (lo, hi)))
    return lines


class CompositeEncoder:
    """A monochrome CCIR camera's composite output, one frame per :meth:`encode_frame` call.

    ``standard``: the timing (:data:`drivers.video.standards.PAL` / ``NTSC``);
    ``sim_rate_hz``: samples per second of the returned signal (default 4 x the square-pixel
    clock); ``bandwidth_hz``: the camera's first-order low-pass (-3 dB); ``snr_db``: peak-to-
    peak luma (0.7 V) over RMS noise, None = noiseless (settable between frames);
    ``line_rate_error_ppm``: the source's line-rate error (a video recorder; +1000 = 0.1 %
    fast)."""

    def __init__(self, standard: VideoStandard = PAL, sim_rate_hz: float | None = None,
                 bandwidth_hz: float = 5.0e6, snr_db: float | None = None, seed: int = 0,
                 line_rate_error_ppm: float = 0.0) -> None:
        self.standard = standard
        self.layout = vertical_layout(standard)
        self.sim_rate_hz = float(sim_rate_hz if sim_rate_hz is not None
                                 else 4.0 * scheme_for(standard, SQUARE_NAME).clock_hz)
        self.bandwidth_hz = bandwidth_hz
        self.line_rate_error_ppm = line_rate_error_ppm
        a, h = first_order_kernel(bandwidth_hz, self.sim_rate_hz)
        self._lam = -math.log(a)                 # filter decay per sample
        self._filter = _Fir(h)
        self.snr_db = snr_db
        # White input noise per volt of output RMS: the filter passes (1 - a) / (1 + a).
        self._noise_gain = math.sqrt((1.0 + a) / (1.0 - a))
        self._rng = np.random.default_rng(seed)
        self._lines = _frame_lines(standard, self.layout)
        self._active = [(i, ln.row) for i, ln in enumerate(self._lines) if ln.row is not None]
        self._dt = (1.0 + line_rate_error_ppm * 1e-6) / self.sim_rate_hz   # source s / sample
        self._spl = standard.line_s / self._dt                     # samples per source line
        self._emitted = 0            # samples returned so far
        self._origin = 0.0           # sample position of the current timeline's line 0 0H
        self._line = 0               # lines of the current timeline already encoded
        self._last_frame = 0.0
        # The uniform grid (every line starts on a sample): its sync part and, per sites_h,
        # the staircase maps, computed once.
        self._uniform: tuple[np.ndarray, np.ndarray] | None = None
        self._maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def snr_db(self) -> float | None:
        """Peak-to-peak luma over RMS noise [dB]; None = noiseless."""
        return self._snr_db

    @snr_db.setter
    def snr_db(self, value: float | None) -> None:
        self._snr_db = value
        self.noise_rms_v = 0.0 if value is None else WHITE_V / 10.0 ** (value / 20.0)

    # -- time ------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Signal time [s] of the next sample to be returned."""
        return self._emitted / self.sim_rate_hz

    @property
    def line_period_s(self) -> float:
        """The source's line period in signal time [s]: ``line_s / (1 + ppm 1e-6)``."""
        return self._spl / self.sim_rate_hz

    @property
    def next_frame_s(self) -> float:
        """Signal time [s] of the next frame's line-1 0H (the ideal, unfiltered edge)."""
        return (self._origin + self._line * self._spl) / self.sim_rate_hz

    @property
    def last_frame_s(self) -> float:
        """Signal time [s] of the last encoded frame's line-1 0H."""
        return self._last_frame

    # -- signal ----------------------------------------------------------------------------

    def encode_frame(self, sites: np.ndarray) -> np.ndarray:
        """One frame of photo-site luma ``(active_lines_per_frame, sites_h)`` (1.0 = white;
        linear RGB ``(.., sites_h, 3)`` is reduced to 0.299 R + 0.587 G + 0.114 B, a
        monochrome sensor) -> float32 volts, all ``standard.lines`` lines from line 1's 0H."""
        std = self.standard
        sites = np.asarray(sites, dtype=np.float32)
        if sites.ndim == 3 and sites.shape[2] == 3:
            sites = sites.dot(np.array([0.299, 0.587, 0.114], dtype=np.float32))
        if sites.ndim != 2 or sites.shape[0] != std.active_lines_per_frame:
            raise ValueError(f"sites must be ({std.active_lines_per_frame}, sites_h), "
                             f"got {sites.shape}")
        pos = self._origin + (self._line + np.arange(std.lines + 1)) * self._spl
        starts = np.ceil(pos - 1e-7).astype(np.int64)
        counts = np.diff(starts)
        phase = (starts[:-1] - pos[:-1]) * self._dt               # [s] after each 0H, >= 0
        width = int(counts.max())
        x = self._sync_part(phase, counts, width)
        self._add_video(x, phase, sites)
        flat = x.reshape(-1) if np.all(counts == width) else \
            x[np.arange(width)[None, :] < counts[:, None]]
        if self.noise_rms_v > 0:
            flat += self._noise(len(flat), self.noise_rms_v)
        self._last_frame = pos[0] / self.sim_rate_hz
        self._line += std.lines
        self._emitted += len(flat)
        return self._filter(flat)

    def no_signal(self, duration_s: float, noise_rms_v: float | None = None) -> np.ndarray:
        """``duration_s`` of a lost signal: no pulses, noise around 0 V (RMS ``noise_rms_v``;
        default the configured noise, or 5 mV if the encoder is noiseless). The next frame
        starts a new timeline at the following sample (a camera powered up again)."""
        n = max(0, round(duration_s * self.sim_rate_hz))
        rms = noise_rms_v if noise_rms_v is not None else (self.noise_rms_v or 0.005)
        x = self._noise(n, rms)
        self._emitted += n
        self._origin, self._line = float(self._emitted), 0
        return self._filter(x)

    def _noise(self, n: int, rms_v: float) -> np.ndarray:
        """White noise at the filter input for an output RMS of ``rms_v``, float32 (n,)."""
        table = _gaussian_table() * np.float32(rms_v * self._noise_gain)
        return table[self._rng.integers(0, len(table), n, dtype=np.uint16)]

    # -- frame construction ------------------------------------------------------------------

    def _is_uniform(self, phase: np.ndarray, counts: np.ndarray, width: int) -> bool:
        return bool(np.all(counts == width)) and bool(np.all(phase < 1e-6 * self._dt))

    def _sync_part(self, phase: np.ndarray, counts: np.ndarray, width: int) -> np.ndarray:
        """The sync pulses of every line on the sample grid [V], float32 (lines, width)."""
        uniform = self._is_uniform(phase, counts, width)
        if uniform and self._uniform is not None and self._uniform[0].shape[1] == width:
            return self._uniform[0].copy()
        x = np.zeros((self.standard.lines, width), dtype=np.float32)
        for index, line in enumerate(self._lines):
            for start, end in line.pulses:
                _add_box(x[index], (start - phase[index]) / self._dt,
                         (end - phase[index]) / self._dt, SYNC_V, self._lam)
        if uniform:
            self._uniform = (x.copy(), counts)
        return x

    def _staircase_maps(self, phase: np.ndarray, c0: int, c1: int,
                        sites_h: int) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps from the samples ``c0 .. c1 - 1`` of each active line into the
        padded site levels: sample value = ``lv[q] + w (lv[q + 1] - lv[q])`` at x = q + w
        (w quantised to 1/32 by remap: a site boundary moves by <= 1/64 sample). Cached on
        the uniform grid."""
        std = self.standard
        site_s = std.active_s / sites_h
        r = self._dt / site_s                       # sample interval in sites
        if r >= 1.0:
            raise ValueError(f"simulation rate too low for {sites_h} sites per line")
        index = np.array([i for i, _ in self._active])
        uniform = bool(np.all(phase < 1e-6 * self._dt))
        if uniform and sites_h in self._maps:
            return self._maps[sites_h]
        lead = np.zeros((len(index), 1)) if uniform else phase[index, None]
        t = lead + np.arange(c0, c1)[None, :] * self._dt
        u = (t - std.active_start_s) / site_s       # the interval is (u - r, u] in sites
        qf = np.floor(u)
        w = np.minimum((u - qf) / r, 1.0)           # share of the interval in site q
        w = np.expm1(-self._lam * w) / np.expm1(-self._lam)   # ... as the filter weighs it
        map_x = (np.clip(qf + 1.0, 0.0, sites_h + 2.0) + w).astype(np.float32)
        map_y = np.broadcast_to(np.arange(len(index), dtype=np.float32)[:, None], map_x.shape)
        maps = cv2.convertMaps(map_x, np.ascontiguousarray(map_y), cv2.CV_16SC2)
        if uniform:
            self._maps[sites_h] = maps
        return maps

    def _add_video(self, x: np.ndarray, phase: np.ndarray, sites: np.ndarray) -> None:
        """Add the active lines' site staircase (area mean per sample interval) to ``x``."""
        std = self.standard
        sites_h = sites.shape[1]
        # Columns whose interval can touch the active picture.
        c0 = max(0, math.floor(std.active_start_s / self._dt) - 1)
        c1 = min(x.shape[1], math.ceil((std.active_start_s + std.active_s) / self._dt) + 2)
        map1, map2 = self._staircase_maps(phase, c0, c1, sites_h)
        rows = np.array([row for _, row in self._active])
        # Padded levels [0, 0, v_0 .. v_{n-1}, 0, 0] [V].
        lv = np.zeros((len(rows), sites_h + 4), dtype=np.float32)
        np.clip(sites[rows], 0.0, SUPER_WHITE, out=lv[:, 2:sites_h + 2])
        lv *= np.float32(WHITE_V)
        video = cv2.remap(lv, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        full = (std.active_start_s, std.active_start_s + std.active_s)
        for k, (i, _) in enumerate(self._active):
            lo, hi = self._lines[i].window
            if (lo, hi) != full:                   # a half line: cut at the new bound(s)
                lo = lo if lo != full[0] else -1.0
                hi = hi if hi != full[1] else 1.0
                cover = np.zeros(c1 - c0, dtype=np.float32)
                _add_box(cover, (lo - phase[i]) / self._dt - c0,
                         (hi - phase[i]) / self._dt - c0, 1.0, self._lam)
                video[k] *= cover
        index = np.array([i for i, _ in self._active])
        for block in np.split(np.arange(len(index)), np.flatnonzero(np.diff(index) != 1) + 1):
            x[index[block[0]]:index[block[-1]] + 1, c0:c1] += video[block]
