"""The analog camera's composite output against the 625/50 reference (timing, levels, the
vertical interval, the line numbering), measured with a crossing detector of the test's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.video.standards import NTSC, PAL
from sims.video.composite import CompositeEncoder

FS = 59.0e6                                   # the default: 4 x 14.75 MHz
TAU = 1.0 / (2.0 * math.pi * 5.0e6)           # the camera's 5 MHz first-order low-pass
EDGE_DELAY = TAU * math.log(2.0)              # half-amplitude point of a filtered step: 22 ns
H = 64e-6
SPL = 3776                                    # samples per line at 59 MHz


def crossings(sig: np.ndarray, level: float, fs: float = FS) -> tuple[np.ndarray, np.ndarray]:
    """Falling and rising crossings of ``level`` [s], linearly interpolated."""
    below = sig < level
    f = np.flatnonzero(~below[:-1] & below[1:])
    r = np.flatnonzero(below[:-1] & ~below[1:])
    tf = (f + (sig[f] - level) / (sig[f] - sig[f + 1])) / fs
    tr = (r + (level - sig[r]) / (sig[r + 1] - sig[r])) / fs
    return tf, tr


def pulses(sig: np.ndarray, fs: float = FS) -> tuple[np.ndarray, np.ndarray]:
    """(falling-edge time, width) of each sync pulse, sliced at -0.15 V."""
    tf, tr = crossings(sig, -0.15, fs)
    if tr[0] < tf[0]:
        tr = tr[1:]
    n = min(len(tf), len(tr))
    return tf[:n], tr[:n] - tf[:n]


def expected_pulse(h: int) -> str | None:
    """The 625-line pulse at half line h (0 = line 1's 0H), from the standard's numbering:
    field 1 pre-equalising 623b-625, broad 1-3a, post-equalising 3b-5; field 2 pre-equalising
    311-313a, broad 313b-315, post-equalising 316-318a; a line sync at every other 0H."""
    line, second_half = h // 2 + 1, h % 2 == 1
    pos = line + (0.5 if second_half else 0.0)
    if 1 <= pos <= 3 or 313.5 <= pos <= 315.5:
        return "broad"
    if 623.5 <= pos <= 625.5 or 3.5 <= pos <= 5.5 or 311 <= pos <= 313 or 316 <= pos <= 318:
        return "equalising"
    return None if second_half else "sync"


@pytest.fixture(scope="module")
def grey():
    enc = CompositeEncoder(PAL)
    sig = enc.encode_frame(np.full((576, 604), 0.5, np.float32))
    return enc, sig


def test_frame_is_625_lines_of_64_us(grey):
    enc, sig = grey
    assert enc.sim_rate_hz == FS
    assert sig.dtype == np.float32
    assert len(sig) == 625 * SPL                  # 40 ms
    tf, width = pulses(sig)
    assert len(tf) == 625 + 15                    # a pulse at every 0H, 15 more at H/2
    half_lines = np.round((tf - EDGE_DELAY) / (H / 2)).astype(int)
    np.testing.assert_allclose(tf, half_lines * H / 2 + EDGE_DELAY, atol=2e-9)
    whole = tf[half_lines % 2 == 0]
    assert len(whole) == 625
    np.testing.assert_allclose(np.diff(whole), H, atol=1e-10)
    # Field 2 begins 312.5 lines (20 ms) after field 1: its first broad pulse.
    broad = tf[width > 20e-6]
    assert broad[0] == pytest.approx(EDGE_DELAY, abs=2e-9)
    assert broad[5] == pytest.approx(312.5 * H + EDGE_DELAY, abs=2e-9)
    assert enc.next_frame_s == pytest.approx(0.040)
    assert enc.time_s == pytest.approx(0.040)


def test_pulse_widths_and_the_vertical_interval(grey):
    _, sig = grey
    tf, width = pulses(sig)
    half_lines = np.round((tf - EDGE_DELAY) / (H / 2)).astype(int)
    nominal = {"sync": 4.7e-6, "equalising": 2.35e-6, "broad": 27.3e-6}
    seen = dict(zip(half_lines.tolist(), width.tolist(), strict=True))
    for h in range(1250):
        kind = expected_pulse(h)
        if kind is None:
            assert h not in seen, f"unexpected pulse at half line {h}"
        else:
            assert seen[h] == pytest.approx(nominal[kind], abs=3e-9), (h, kind)
    counts = {k: sum(expected_pulse(h) == k for h in range(1250)) for k in nominal}
    assert counts == {"sync": 625 - 15, "equalising": 20, "broad": 10}   # 15 0Hs in the VIs
    # 5 broad at lines 1, 1.5, 2, 2.5, 3 and at 313.5 .. 315.5.
    assert [h for h in sorted(seen) if seen[h] > 20e-6] == [0, 1, 2, 3, 4,
                                                            625, 626, 627, 628, 629]


def test_levels_sync_blanking_white_superwhite():
    enc = CompositeEncoder(PAL)
    sites = np.ones((576, 604), np.float32)
    sites[100] = 1.5            # super-white: clipped at 110 % = 0.770 V
    sites[102] = 1.05           # super-white inside the headroom
    sites[104] = -0.2           # below black: clipped at 0 V
    lines = enc.encode_frame(sites).reshape(625, SPL)
    us = lambda t: round(t * 1e-6 * FS)     # noqa: E731 - sample index of a time in us
    line = lines[99]                          # line 100, a white line of field 1 (row 154)
    assert np.all(np.abs(line[us(0.5):us(4.2)] + 0.300) < 1e-5)       # sync tip
    assert np.all(np.abs(line[us(5.2):us(10.2)]) < 1e-5)              # back porch
    assert np.all(np.abs(line[us(11):us(62)] - 0.700) < 1e-5)         # white
    assert np.all(np.abs(line[us(63.0):]) < 1e-5)                     # front porch
    assert np.all(np.abs(lines[22 + 50, us(11):us(62)] - 0.770) < 1e-5)   # row 100
    assert np.all(np.abs(lines[22 + 51, us(11):us(62)] - 0.735) < 1e-5)   # row 102
    assert np.all(np.abs(lines[22 + 52, us(11):us(62)]) < 1e-5)           # row 104
    assert lines.max() == pytest.approx(0.770, abs=1e-5)
    assert lines.min() == pytest.approx(-0.300, abs=1e-5)


def test_active_video_window_and_lines():
    enc = CompositeEncoder(PAL)
    lines = enc.encode_frame(np.ones((576, 604), np.float32)).reshape(625, SPL)
    t = np.arange(SPL) / FS
    active = [n for n in range(1, 626) if lines[n - 1][t > 5.5e-6].max() > 0.35]
    assert active == list(range(23, 311)) + list(range(336, 624))      # 2 x 288
    for n in (24, 100, 310, 336, 500, 622):
        up, down = crossings(-lines[n - 1], -0.35)                        # rises of +0.35
        assert up[-1] - EDGE_DELAY == pytest.approx(10.5e-6, abs=2e-9)   # 10.5 us after 0H
        assert down[-1] - up[-1] == pytest.approx(52e-6, abs=2e-9)
    # The half lines: 23 carries video from H/2, 623 up to H/2 - 1.5 us (then equalising).
    up, down = crossings(-lines[22], -0.35)
    assert up[-1] - EDGE_DELAY == pytest.approx(32e-6, abs=2e-9)
    up, down = crossings(-lines[622], -0.35)
    assert down[-1] - up[-1] == pytest.approx(20e-6, abs=2e-9)
    tf, width = pulses(lines[622])
    assert tf[1] == pytest.approx(32e-6 + EDGE_DELAY, abs=2e-9)
    assert width[1] == pytest.approx(2.35e-6, abs=3e-9)


def test_rows_map_to_field_lines():
    enc = CompositeEncoder(PAL)
    rows = ((np.arange(576, dtype=np.float32) + 1) / 600)[:, None].repeat(604, 1)
    lines = enc.encode_frame(rows).reshape(625, SPL)
    late, early = round(40e-6 * FS), round(20e-6 * FS)   # the half lines 23 and 623
    for k in (0, 1, 143, 287):
        # top field (field 1) = even rows on lines 23.., bottom = odd rows on lines 336..
        assert lines[23 + k - 1, late] == pytest.approx(0.7 * (2 * k + 1) / 600, abs=1e-6)
        assert lines[336 + k - 1, early] == pytest.approx(0.7 * (2 * k + 2) / 600, abs=1e-6)


def test_noise_rms_matches_snr_and_no_signal():
    enc = CompositeEncoder(PAL, snr_db=30.0, seed=4)
    lines = enc.encode_frame(np.zeros((576, 604), np.float32)).reshape(625, SPL)
    noise = lines[100:300, 700:3500]
    assert noise.std() == pytest.approx(0.7 / 10 ** 1.5, rel=0.03)     # 22.1 mV
    assert abs(noise.mean()) < 1e-3
    # Band-limited by the camera: neighbouring samples are correlated (a = 0.59).
    flat = noise.reshape(-1).astype(np.float64)
    assert np.corrcoef(flat[:-1], flat[1:])[0, 1] == pytest.approx(
        math.exp(-2 * math.pi * 5e6 / FS), abs=0.02)
    quiet = enc.no_signal(0.012)
    assert len(quiet) == round(0.012 * FS)
    assert quiet.min() > -0.15                                          # nothing to slice
    assert quiet.std() == pytest.approx(0.7 / 10 ** 1.5, rel=0.05)
    # The camera comes back with a new timeline: line 1's 0H at the next sample.
    assert enc.next_frame_s == pytest.approx(0.052)
    again = enc.encode_frame(np.zeros((576, 604), np.float32))
    tf, width = pulses(np.concatenate([quiet[-100:], again]))
    assert tf[0] - 100 / FS == pytest.approx(EDGE_DELAY, abs=25e-9)       # noise: 5 ns RMS
    assert width[0] == pytest.approx(27.3e-6, abs=35e-9)


def test_frames_join_into_one_signal():
    one = CompositeEncoder(PAL)
    sites = np.random.default_rng(2).random((576, 604), dtype=np.float32)
    a, b = one.encode_frame(sites), one.encode_frame(sites)
    np.testing.assert_allclose(a, b, atol=1e-6)                    # same frame, same signal
    tf, width = pulses(np.concatenate([a, b]))
    assert len(tf) == 2 * 640
    assert tf[640] == pytest.approx(0.040 + EDGE_DELAY, abs=2e-9)
    assert width[640] == pytest.approx(27.3e-6, abs=3e-9)


def test_video_recorder_line_rate():
    error = 1e-3
    enc = CompositeEncoder(PAL, line_rate_error_ppm=error * 1e6)
    sig = np.concatenate([enc.encode_frame(np.ones((576, 604), np.float32)) for _ in range(2)])
    line = H / (1 + error)
    assert enc.line_period_s == pytest.approx(line, rel=1e-12)
    assert len(sig) == math.ceil(2 * 625 * SPL / (1 + error))       # no whole samples per line
    tf, width = pulses(sig)
    assert len(tf) == 2 * 640
    half_lines = np.round((tf - EDGE_DELAY) / (line / 2)).astype(int)
    np.testing.assert_allclose(tf, half_lines * line / 2 + EDGE_DELAY, atol=3e-9)
    whole = tf[half_lines % 2 == 0]
    assert len(whole) == 1250
    np.testing.assert_allclose(np.diff(whole), line, atol=2e-9)
    up, _ = crossings(-sig, -0.35)
    start = up - whole[np.searchsorted(whole, up) - 1]
    assert np.median(start) == pytest.approx(10.5e-6 / (1 + error), abs=3e-9)


def test_ntsc_frame():
    enc = CompositeEncoder(NTSC)
    assert enc.sim_rate_hz == pytest.approx(4 * 135e6 / 11)
    sig = enc.encode_frame(np.full((480, 604), 0.5, np.float32))
    assert len(sig) == 525 * 3120
    tf, width = pulses(sig, enc.sim_rate_hz)
    assert len(tf) == 525 + 18                    # 6 + 6 + 6 pulses per field, 9 at H/2
    broad = tf[width > 20e-6]
    assert len(broad) == 12
    assert broad[0] == pytest.approx(3 * NTSC.line_s + EDGE_DELAY, abs=3e-9)   # line 4
    assert broad[6] - broad[0] == pytest.approx(262.5 * NTSC.line_s, abs=3e-9)


def test_rejects_wrong_shapes():
    enc = CompositeEncoder(PAL)
    with pytest.raises(ValueError):
        enc.encode_frame(np.zeros((288, 604), np.float32))
    with pytest.raises(ValueError):
        CompositeEncoder(PAL, bandwidth_hz=40e6)
