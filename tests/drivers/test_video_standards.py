"""The timing model against the reference (ccir-v4l2.md sections 1-2)."""

from __future__ import annotations

from fractions import Fraction

import pytest

from drivers.video import standards as s
from drivers.video.source import STD_NTSC_M, STD_PAL
from drivers.video.standards import (
    BT601,
    NTSC,
    PAL,
    SQUARE,
    SamplingScheme,
    VideoStandard,
    active_window,
    pixel_aspect,
    scheme_for,
)

US = 1e-6


def test_pal_line_timing() -> None:
    assert isinstance(PAL, VideoStandard)
    assert PAL.lines == 625 and PAL.field_lines == 312.5
    assert PAL.line_s == pytest.approx(64 * US)
    assert PAL.line_s * PAL.lines == pytest.approx(PAL.frame_s)
    assert PAL.field_s == pytest.approx(20e-3) and PAL.frame_s == pytest.approx(40e-3)
    assert PAL.hsync_s == pytest.approx(4.7 * US)
    assert PAL.active_s == pytest.approx(52 * US)
    assert PAL.blanking_s == pytest.approx(12 * US)   # not the 12.3 us tolerance extreme
    assert PAL.front_porch_s == pytest.approx(1.5 * US)   # decision
    assert PAL.back_porch_s == pytest.approx(5.8 * US)
    assert PAL.active_start_s == pytest.approx(10.5 * US)
    parts = PAL.hsync_s + PAL.back_porch_s + PAL.active_s + PAL.front_porch_s
    assert parts == pytest.approx(PAL.line_s)


def test_pal_lines_and_fields() -> None:
    assert PAL.active_lines_per_field == 288 and PAL.active_lines_per_frame == 576
    assert PAL.first_active_line == (23, 336)
    last_field1 = PAL.first_active_line[0] + PAL.active_lines_per_field - 1
    last_field2 = PAL.first_active_line[1] + PAL.active_lines_per_field - 1
    assert (last_field1, last_field2) == (310, 623)
    assert PAL.top_field_first
    assert PAL.v4l2_std_id == STD_PAL == 0xFF
    assert PAL.equalising_s == pytest.approx(2.35 * US)
    assert PAL.broad_s == pytest.approx(27.3 * US)
    # broad pulse + its 4.7 us serration make half a line
    assert PAL.broad_s + 4.7 * US == pytest.approx(PAL.line_s / 2)


def test_pal_sampling_schemes() -> None:
    assert isinstance(BT601, SamplingScheme) and BT601.name == "bt601"
    assert (BT601.clock_hz, BT601.total_samples, BT601.active_samples) == (13.5e6, 864, 720)
    assert (SQUARE.clock_hz, SQUARE.total_samples, SQUARE.active_samples) == (14.75e6, 944, 768)
    for scheme in (BT601, SQUARE):
        assert scheme.total_samples / scheme.clock_hz == pytest.approx(PAL.line_s)
    # 14.75 MHz x 64 us = 944; the chapter's 14.8 gives 947.2 and its 956 needs 14.9375 MHz
    assert SQUARE.clock_hz * PAL.line_s == pytest.approx(944)
    assert 14.8e6 * PAL.line_s == pytest.approx(947.2)
    assert 956 / PAL.line_s == pytest.approx(14.9375e6)
    assert PAL.active_s * BT601.clock_hz == pytest.approx(702)
    assert BT601.active_samples / BT601.clock_hz == pytest.approx(53.333 * US, rel=1e-4)
    assert PAL.active_s * 14.75e6 == pytest.approx(767)
    assert 704 * Fraction(12, 11) == 768


def test_first_sample_centres_the_active_samples_on_the_picture() -> None:
    assert BT601.first_sample_s == pytest.approx(10.5 * US - (720 / 13.5e6 - 52 * US) / 2)
    assert BT601.first_sample_s == pytest.approx(9.8333 * US, abs=1e-10)
    assert SQUARE.first_sample_s == pytest.approx(10.5 * US - 0.0339 * US, abs=1e-10)
    for scheme in (BT601, SQUARE):
        start = scheme.sample_time(0)
        end = scheme.sample_time(scheme.active_samples)
        assert (start + end) / 2 == pytest.approx(PAL.active_start_s + PAL.active_s / 2)


def test_active_window() -> None:
    assert active_window(PAL, BT601) == pytest.approx((9.0, 702.0))
    assert active_window(PAL, "bt601") == pytest.approx((9.0, 702.0))
    first, width = active_window(PAL, SQUARE)
    assert first == pytest.approx(0.5) and width == pytest.approx(767.0)
    # the window's start is the instant the picture starts
    first, _ = active_window(PAL, BT601)
    assert BT601.sample_time(first) == pytest.approx(PAL.active_start_s)


def test_pixel_aspect_is_v4l2_y_over_x() -> None:
    assert pixel_aspect(PAL, BT601) == Fraction(54, 59)
    assert pixel_aspect(PAL, "square") == 1
    assert pixel_aspect(NTSC, BT601) == Fraction(11, 10)   # the PAL object names the scheme
    assert pixel_aspect(NTSC, "square") == 1
    # = sampling clock / square clock
    assert float(pixel_aspect(PAL, BT601)) == pytest.approx(13.5 / 14.75)
    # 59/54 (pasp, x/y) and the H.264 12/11 differ by 0.16 % (649/648: 0.154 %)
    assert float(Fraction(59, 54) / Fraction(12, 11)) - 1 == pytest.approx(0.0016, abs=1e-4)
    # the naive 720 -> 768 stretch is 2.4 % too narrow
    assert 1 - float(Fraction(768, 720) / Fraction(59, 54)) == pytest.approx(0.024, abs=5e-4)


def test_ntsc_eia_525_60() -> None:
    assert NTSC.lines == 525 and NTSC.field_lines == 262.5
    assert NTSC.fields_per_s == pytest.approx(59.94, abs=1e-3)
    assert NTSC.line_s == pytest.approx(63.556 * US, abs=1e-9)
    assert NTSC.line_s * NTSC.lines == pytest.approx(NTSC.frame_s)
    assert NTSC.hsync_s == pytest.approx(4.7 * US)
    assert NTSC.front_porch_s == pytest.approx(1.5 * US)
    assert NTSC.back_porch_s == pytest.approx(4.7 * US)
    assert NTSC.active_s == pytest.approx(52.6555 * US, abs=1e-9)
    assert NTSC.active_lines_per_field == 240 and NTSC.active_lines_per_frame == 480
    assert not NTSC.top_field_first
    assert NTSC.v4l2_std_id == STD_NTSC_M == 0xB000
    bt601, square = scheme_for(NTSC, "bt601"), scheme_for(NTSC, SQUARE)
    assert (bt601.clock_hz, bt601.total_samples, bt601.active_samples) == (13.5e6, 858, 720)
    assert square.clock_hz == pytest.approx(12_272_727, abs=1)
    assert (square.total_samples, square.active_samples) == (780, 640)
    for scheme in (bt601, square):
        assert scheme.total_samples / scheme.clock_hz == pytest.approx(NTSC.line_s)
    first, width = active_window(NTSC, square)
    assert width > 640 and first < 0     # the NTSC picture is wider than 640 square samples


def test_scheme_for() -> None:
    assert scheme_for(PAL, "bt601") is BT601 and scheme_for(PAL, SQUARE) is SQUARE
    assert scheme_for(NTSC, BT601).total_samples == 858
    with pytest.raises(ValueError):
        scheme_for(PAL, "4fsc")


def test_docstring_states_the_corrections_and_decisions() -> None:
    doc = s.__doc__ or ""
    for figure in ("51.7", "12.3", "14.8", "956", "14.75", "944", "1.5 us"):
        assert figure in doc
