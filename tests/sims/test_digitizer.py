"""The grabber's analog front end on the camera's composite signal: sync separation under
noise, field identification, the line-locked PLL (a video recorder source, a drifting crystal,
jitter), loss of sync, the analog path against the fast path, and the requantisation of
photo sites into samples (chapter 8.5.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.video.standards import BT601, NTSC, PAL, SQUARE, scheme_for
from sims.video.composite import CompositeEncoder
from sims.video.digitizer import Digitizer, detect_pulses
from sims.video.fastpath import (
    quantise_y,
    rgb_to_grey,
    rgb_to_yuyv,
    sample_sites,
    site_index_map,
)

H = 64e-6
TAU = 1.0 / (2.0 * math.pi * 5.0e6)
EDGE_DELAY = TAU * math.log(2.0)          # the camera filter's delay of a half-amplitude point


def digitise(frames, sites, *, encoder=None, chunk=None, scheme=BT601, **kwargs):
    """Encode ``frames`` frames of ``sites`` and digitise them; (fields, digitizer, signal)."""
    enc = encoder or CompositeEncoder(PAL)
    sig = np.concatenate([enc.encode_frame(sites) for _ in range(frames)])
    dig = Digitizer(enc.standard, scheme, enc.sim_rate_hz, **kwargs)
    step = chunk or len(sig)
    fields = []
    for k in range(0, len(sig), step):
        fields += dig.feed(sig[k:k + step])
    return fields, dig, sig


def field_reference(frame: np.ndarray, parity: str) -> np.ndarray:
    return frame[0::2] if parity == "top" else frame[1::2]


LEVELS = (50.5, 75.5, 100.5, 125.5, 150.5, 175.5, 200.5)


def edge_columns(y: np.ndarray, levels=LEVELS) -> np.ndarray:
    """Per row: where the rising ramp crosses the codes ``levels``, interpolated and averaged
    over the levels (so that the codes' 1-code steps average out) [samples]."""
    y = y.astype(np.float64)
    rows = np.arange(len(y))
    found = []
    for level in levels:
        above = y >= level
        k = np.argmax(above[:, 1:] & ~above[:, :-1], axis=1)
        found.append(k + (level - y[rows, k]) / (y[rows, k + 1] - y[rows, k]))
    return np.mean(found, axis=0)


RAMP = np.clip((np.arange(604, dtype=np.float32) - 290) / 24, 0, 1)[None, :].repeat(576, 0)


# -- sync separation ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def noisy():
    enc = CompositeEncoder(PAL, snr_db=30.0, seed=3)
    return digitise(3, np.full((576, 604), 0.5, np.float32), encoder=enc, chunk=777_777)


def test_every_sync_edge_found_under_30_db(noisy):
    _, _, sig = noisy
    t, width = detect_pulses(sig, 59e6)
    assert len(t) == 3 * 640                            # every 0H and every half-line pulse
    half_lines = np.round((t - EDGE_DELAY) / (H / 2))
    error = t - half_lines * H / 2 - EDGE_DELAY
    # 0.7 V / 30 dB = 22 mV RMS over a 0.3 V edge of 70 ns: ~5 ns RMS per edge.
    assert np.abs(error).max() < 25e-9
    assert error.std() < 7e-9
    kinds = np.digitize(width, [1.5e-6, 3.5e-6, 9.4e-6, 15e-6, 32e-6])
    assert np.bincount(kinds, minlength=6).tolist() == [0, 3 * 20, 3 * 610, 0, 3 * 10, 0]


def test_fields_top_first_every_line_locked(noisy):
    fields, dig, _ = noisy
    # The stream starts at field 1's vertical sync, before the PLL could lock: field 1 of the
    # first frame is lost, the rest all arrive.
    assert [f.parity for f in fields] == ["bottom", "top", "bottom", "top", "bottom"]
    assert [f.sequence for f in fields] == [0, 1, 2, 3, 4]
    for f in fields:
        assert f.y.shape == (288, 720) and f.y.dtype == np.uint8
        assert f.locked and f.lines_seen == 288
        field_1 = f.parity == "top"
        frame_start = math.floor(f.start_s / 0.040 + 1e-6) * 0.040
        # top = field 1, starting on line 1's 0H; bottom = field 2, 312.5 lines later.
        assert f.start_s - frame_start == pytest.approx(
            (0.0 if field_1 else 312.5 * H) + EDGE_DELAY, abs=25e-9)
        first = 23 if field_1 else 336
        ideal = frame_start + (first - 1 + np.arange(288)) * H + EDGE_DELAY
        assert np.abs(f.line_0h_s - ideal).max() < 8e-9      # the PLL smooths the 5 ns
        assert f.y[1:, 30:690].mean() == pytest.approx(16 + 219 * 0.5, abs=0.5)
    # Top first: each frame's top field starts 20 ms before its bottom field.
    tops = [f.start_s for f in fields if f.parity == "top"]
    bottoms = [f.start_s for f in fields if f.parity == "bottom"]
    assert all(any(abs(b - t - 0.020) < 1e-6 for b in bottoms) for t in tops)
    assert dig.spurious_pulses == 0 and dig.lines_bridged == 0 and dig.fields_dropped == 0
    assert dig.acquisitions == 1 and dig.lock_losses == 0 and dig.locked


def test_any_chunking_gives_the_same_fields():
    sites = np.random.default_rng(5).random((576, 604), dtype=np.float32)
    whole, _, _ = digitise(2, sites)
    pieces, _, _ = digitise(2, sites, chunk=100_003)
    tiny, _, _ = digitise(1, sites, chunk=9_999)
    assert len(whole) == len(pieces) == 3
    for a, b in zip(whole, pieces, strict=True):
        assert a.parity == b.parity and a.start_s == b.start_s
        np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(tiny[0].y, whole[0].y)


# -- analog path against the fast path -------------------------------------------------------

@pytest.mark.parametrize("scheme", [BT601, SQUARE])
def test_analog_path_matches_fast_path_on_smooth_content(scheme):
    yy, xx = np.mgrid[0:576, 0:604].astype(np.float32)
    sites = 0.5 + 0.3 * np.sin(2 * np.pi * xx / 151) * np.cos(2 * np.pi * yy / 97) + \
        0.15 * (xx / 604 - 0.5)
    fields, _, _ = digitise(2, sites, scheme=scheme)
    fast = quantise_y(sample_sites(sites, PAL, scheme))
    _, first, stop = site_index_map(604, PAL, scheme)
    for f in fields:
        ref = field_reference(fast, f.parity)
        # Not the half lines (23: first half blank, 623: second half blank) nor the picture's
        # own edges (black blanking -> picture is an edge).
        rows = slice(1, None) if f.parity == "top" else slice(None, -1)
        diff = np.abs(f.y[rows, first + 3:stop - 3].astype(int) - ref[rows, first + 3:stop - 3])
        assert diff.mean() < 0.5
        assert diff.max() <= 3


def test_noise_shows_as_codes():
    sites = np.full((576, 604), 0.5, np.float32)
    fields, _, _ = digitise(1, sites, encoder=CompositeEncoder(PAL, snr_db=30.0, seed=9))
    diff = fields[0].y[:-1, 20:700].astype(float) - (16 + 219 * 0.5)
    sigma = 219 * 0.7 / 10 ** 1.5 / 0.7           # 22 mV = 6.9 codes
    assert diff.std() == pytest.approx(sigma, rel=0.1)
    assert abs(diff.mean()) < 0.3


@pytest.mark.parametrize("scheme", [BT601, SQUARE])
def test_edges_differ_only_next_to_the_site_boundary(scheme):
    yy, xx = np.mgrid[0:576, 0:604]
    checker = ((xx // 8 + yy // 8) % 2).astype(np.float32) * 0.8 + 0.1   # 175-code steps
    fields, _, _ = digitise(2, checker, scheme=scheme)
    fast = quantise_y(sample_sites(checker, PAL, scheme))
    index, first, stop = site_index_map(604, PAL, scheme)
    block = index // 8
    k = np.arange(scheme.active_samples)
    starts = np.concatenate([[first], np.flatnonzero(np.diff(block)) + 1, [stop]])
    distance = np.min(np.abs(k[:, None] - (starts[None, :] - 0.5)), axis=1)   # to a boundary
    for f in fields:
        diff = np.abs(f.y.astype(int) - field_reference(fast, f.parity))[1:-1]
        near = diff[:, distance < 1]                  # the sample each side of a boundary
        far = diff[:, distance > 2]
        # The low-pass (and its 22 ns) moves the samples beside a step by tens of codes ...
        assert 10 < near.mean() < 40
        assert near.max() <= 175
        # ... and nothing else.
        assert far.mean() < 0.2 and far.max() <= 2
        assert 3 < diff.mean() < 8


# -- requantisation of photo sites (8.5.3) -----------------------------------------------------

@pytest.mark.parametrize("scheme, doubles", [(BT601, 98), (SQUARE, 163)])
def test_requantisation_samples_some_sites_twice(scheme, doubles):
    alternating = np.tile((np.arange(604) % 2).astype(np.float32), (576, 1))
    _, first, stop = site_index_map(604, PAL, scheme)
    fast = quantise_y(sample_sites(alternating, PAL, scheme))[10, first:stop].astype(int)
    # Each run of equal samples is one site: sampled once or twice, never more.
    edges = np.flatnonzero(np.diff(fast)) + 1
    runs = np.diff(np.concatenate([[0], edges, [len(fast)]]))
    site_clock = 604 / 52e-6                          # 11.615 MHz
    samples = round(52e-6 * scheme.clock_hz)          # 702 / 767 in the active line
    assert len(runs) == 604 and runs.sum() == samples == stop - first
    assert np.bincount(runs).tolist() == [0, 604 - doubles, doubles]
    assert doubles == pytest.approx(604 * (scheme.clock_hz / site_clock - 1), abs=1)
    assert set(fast.tolist()) == {16, 235}

    # Through the camera's low-pass the alternation (5.8 MHz) loses contrast: a square wave of
    # half period T through tau swings tanh(T / 2 tau) of the full step ...
    fields, _, _ = digitise(2, alternating, scheme=scheme)
    analog = fields[-1].y[10, first + 4:stop - 4].astype(int)
    swing = 219 * math.tanh(52e-6 / 604 / (2 * TAU))   # 192 codes of 219
    # (+ up to 8: the cubic interpolation between simulation samples overshoots the cusps)
    assert analog.max() - analog.min() == pytest.approx(swing, abs=8)
    assert analog.max() - analog.min() < 0.92 * 219
    # ... and each sample reads a mix of neighbouring sites (the interpolation), so the two
    # samples of a site sampled twice differ, where the held values are equal.
    pairs = np.flatnonzero(runs[2:-2] == 2) + 2
    starts = np.concatenate([[0], edges])[pairs] - 4
    assert np.mean(np.abs(analog[starts] - analog[starts + 1])) > 10
    assert len(np.unique(analog)) > 50


# -- the line-locked clock ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def ramp_nominal():
    fields, dig, _ = digitise(2, RAMP)
    return np.concatenate([edge_columns(f.y[1:-1]) for f in fields])


def test_pll_holds_the_picture_on_a_video_recorder(ramp_nominal):
    nominal = ramp_nominal
    assert np.ptp(nominal) < 1e-9
    error = 1e-3                                          # source lines 0.1 % short
    vcr = CompositeEncoder(PAL, line_rate_error_ppm=error * 1e6)
    fields, dig, _ = digitise(2, RAMP, encoder=vcr)
    assert len(fields) == 3 and all(f.locked and f.lines_seen == 288 for f in fields)
    # Exactly total_samples per (shorter) line: the clock follows the source.
    assert dig.line_period_s == pytest.approx(H / (1 + error), abs=0.2e-9)
    assert dig.sample_clock_hz == pytest.approx(13.5e6 * (1 + error), rel=1e-6)
    for f in fields:
        np.testing.assert_allclose(np.diff(f.line_0h_s), H / (1 + error), atol=0.5e-9)
    columns = np.concatenate([edge_columns(f.y[1:-1]) for f in fields])
    assert abs(columns.mean() - nominal.mean()) < 0.05       # samples
    assert columns.std() < 0.05 and np.ptp(columns) < 0.15
    # A fixed 13.5 MHz clock started on each line sync instead: the picture is squeezed by
    # the recorder's 0.1 %, the ramp (37 us after 0H) lands 0.5 sample early.
    fields, _, _ = digitise(2, RAMP, encoder=CompositeEncoder(PAL, line_rate_error_ppm=error * 1e6),
                            line_locked=False)
    fixed = np.concatenate([edge_columns(f.y[1:-1]) for f in fields])
    assert nominal.mean() - fixed.mean() == pytest.approx(error * 37e-6 * 13.5e6, abs=0.1)


def test_pll_ignores_its_own_crystal_drift(ramp_nominal):
    fields, dig, _ = digitise(2, RAMP, drift_ppm=100.0)
    columns = np.concatenate([edge_columns(f.y[1:-1]) for f in fields])
    np.testing.assert_allclose(columns, ramp_nominal, atol=1e-9)
    # Its clock reads 100 ppm fast, so it timestamps and measures lines 100 ppm long.
    assert dig.line_period_s == pytest.approx(H * (1 + 1e-4), rel=1e-9)
    assert fields[0].start_s == pytest.approx((312.5 * H + EDGE_DELAY) * (1 + 1e-4), abs=1e-9)


def test_jitter_scatters_the_picture_by_about_the_jitter(ramp_nominal):
    fields, _, _ = digitise(2, RAMP, jitter_ns=20.0, seed=7)
    # One crossing (of mid-grey) per row: two samples' instants, each off by the jitter.
    columns = np.concatenate([edge_columns(f.y[1:-1], [125.5]) for f in fields])
    sigma = 20e-9 * 13.5e6                                 # 0.27 sample
    assert columns.std() == pytest.approx(sigma, rel=0.3)
    assert abs(columns.mean() - ramp_nominal.mean()) < 0.15
    # Averaged over seven levels (seven sample pairs) the scatter shrinks about sqrt(7)-fold.
    averaged = np.concatenate([edge_columns(f.y[1:-1]) for f in fields])
    assert averaged.std() == pytest.approx(sigma / math.sqrt(7), rel=0.4)


# -- loss of sync --------------------------------------------------------------------------------

def test_loss_of_sync_drops_fields_and_relocks():
    sites = np.full((576, 604), 0.4, np.float32)
    enc = CompositeEncoder(PAL, snr_db=30.0, seed=11)
    dig = Digitizer(PAL, BT601, enc.sim_rate_hz)
    fields = []
    for _ in range(2):
        fields += dig.feed(enc.encode_frame(sites))
    cut = enc.encode_frame(sites)
    fields += dig.feed(cut[:len(cut) * 3 // 4])          # the cable pulled at 110 ms ...
    assert [f.sequence for f in fields] == [0, 1, 2, 3]   # 20, 40, 60, 80 ms
    for _ in range(9):                                    # ... for 90 ms
        fields += dig.feed(enc.no_signal(0.010))
    assert not dig.tracking and not dig.locked
    assert dig.lock_losses == 1 and dig.fields_aborted == 1      # the field at 100 ms
    assert dig.last_loss_s == pytest.approx(0.110, abs=1e-3)
    assert dig.acquisitions == 1 and dig.spurious_pulses == 0   # noise slices no pulses
    back = len(fields)
    for _ in range(3):                                    # signal back at 200 ms
        fields += dig.feed(enc.encode_frame(sites))
    after = fields[back:]
    assert dig.acquisitions == 2 and dig.locked
    assert dig.last_lock_s == pytest.approx(0.200 + 6 * H, abs=1e-6)   # line 7's sync
    # The first field after the return is the bottom field of the same frame (its field 1
    # went by while the PLL acquired): within one field of the signal.
    assert after[0].start_s == pytest.approx(0.220, abs=1e-6) and after[0].parity == "bottom"
    assert [f.parity for f in after] == ["bottom", "top", "bottom", "top", "bottom"]
    assert all(f.locked and f.lines_seen == 288 for f in after)
    # 100 .. 200 ms: six fields dropped (one cut short, five without signal).
    assert dig.fields_dropped == 6
    assert [f.sequence for f in after] == [10, 11, 12, 13, 14]
    assert dig.fields_delivered == 9


# -- NTSC ------------------------------------------------------------------------------------------

def test_ntsc_fields_bottom_first():
    scheme = scheme_for(NTSC, "bt601")
    sites = np.full((480, 640), 0.3, np.float32)
    fields, dig, _ = digitise(2, sites, encoder=CompositeEncoder(NTSC), scheme=scheme)
    assert [f.parity for f in fields] == ["top", "bottom", "top"]
    line = NTSC.line_s
    for f in fields:
        assert f.y.shape == (240, 720) and f.lines_seen == 240
        frame_start = math.floor(f.start_s / NTSC.frame_s + 1e-6) * NTSC.frame_s
        # bottom = field 1: broad pulses from line 4; top = field 2, 262.5 lines later.
        offset = 3 * line if f.parity == "bottom" else 265.5 * line
        assert f.start_s - frame_start == pytest.approx(offset + EDGE_DELAY, abs=5e-9)
        assert np.abs(f.y[:, 30:690].astype(int) - (16 + round(219 * 0.3))).max() <= 1


# -- the fast path's conversions -------------------------------------------------------------------

def test_sample_sites_blanks_outside_the_active_line():
    sites = np.ones((4, 604, 3), np.float32)
    out = sample_sites(sites, PAL, BT601)
    assert out.shape == (4, 720, 3) and out.dtype == np.float32
    picture = np.flatnonzero(out[0, :, 0] > 0)
    assert (picture[0], picture[-1]) == (9, 710)           # 702 samples of 52 us
    square = sample_sites(sites[..., 0], PAL, SQUARE)
    assert square.shape == (4, 768)
    assert np.flatnonzero(square[0] == 0).tolist() == [0]


def test_quantise_and_colour_conversions():
    assert quantise_y(np.array([-1.0, 0.0, 0.5, 1.0, 1.2])).tolist() == [0, 16, 126, 235, 255]
    primaries = np.array([[[1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 1],
                           [1, 1, 1], [0, 0, 0]]], np.float32)
    yuyv = rgb_to_yuyv(primaries)
    assert yuyv.shape == (1, 12)
    # Y0 Cb Y1 Cr: red Y 81 Cb 90 Cr 240, blue Y 41 Cb 240 Cr 110, white/black pair mean.
    assert yuyv[0].tolist() == [81, 90, 81, 240, 41, 240, 41, 110, 235, 128, 16, 128]
    assert rgb_to_grey(primaries)[0].tolist() == [81, 81, 41, 41, 235, 16]
    with pytest.raises(ValueError):
        rgb_to_yuyv(np.zeros((2, 3, 3), np.float32))
