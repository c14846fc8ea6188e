"""YUYV conversion and field handling (drivers.video.convert)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.video.convert import (
    bob,
    grey_view,
    split_fields,
    studio_to_full,
    weave,
    yuyv_to,
)
from drivers.video.source import (
    FIELD_BOTTOM,
    FIELD_INTERLACED,
    FIELD_INTERLACED_BT,
    FIELD_INTERLACED_TB,
    FIELD_NONE,
    FIELD_SEQ_BT,
    FIELD_SEQ_TB,
    FIELD_TOP,
)


def studio_ycbcr(rgb: tuple[float, float, float]) -> tuple[int, int, int]:
    """BT.601 studio-range Y, Cb, Cr of gamma-corrected R'G'B' in [0, 1] (the design's)."""
    r, g, b = rgb
    y = 0.299 * r + 0.587 * g + 0.114 * b
    return (round(16 + 219 * y), round(128 + 224 * (b - y) / 1.772),
            round(128 + 224 * (r - y) / 1.402))


def yuyv_image(rgb: tuple[float, float, float], width: int = 8, height: int = 4) -> bytes:
    y, cb, cr = studio_ycbcr(rgb)
    pair = bytes([y, cb, y, cr])
    return pair * (width // 2 * height)


@pytest.mark.parametrize(("rgb", "expected_bgr"), [
    ((1.0, 1.0, 1.0), (255, 255, 255)),
    ((0.0, 0.0, 0.0), (0, 0, 0)),
    ((0.5, 0.5, 0.5), (128, 128, 128)),
    ((1.0, 0.0, 0.0), (0, 0, 255)),
    ((0.0, 1.0, 0.0), (0, 255, 0)),
    ((0.0, 0.0, 1.0), (255, 0, 0)),
    ((0.75, 0.75, 0.0), (0, 191, 191)),     # 75 % yellow
])
def test_yuyv_to_bgr_is_studio_range(rgb: tuple[float, float, float],
                                      expected_bgr: tuple[int, int, int]) -> None:
    data = yuyv_image(rgb)
    bgr = yuyv_to(data, 8, 4, "bgr8")
    assert bgr.shape == (4, 8, 3) and bgr.dtype == np.uint8
    assert np.abs(bgr.astype(int) - expected_bgr).max() <= 3
    rgb8 = yuyv_to(data, 8, 4, "rgb8")
    np.testing.assert_array_equal(rgb8, bgr[:, :, ::-1])


def test_white_235_is_255_and_black_16_is_0() -> None:
    white = bytes([235, 128, 235, 128]) * 4
    black = bytes([16, 128, 16, 128]) * 4
    assert yuyv_to(white, 4, 2, "bgr8").min() >= 254
    assert yuyv_to(black, 4, 2, "bgr8").max() == 0


def test_mono8_is_the_y_plane() -> None:
    rng = np.random.default_rng(1)
    yuyv = rng.integers(0, 256, (6, 10, 2), dtype=np.uint8)
    mono = yuyv_to(yuyv.tobytes(), 10, 6, "mono8")
    np.testing.assert_array_equal(mono, yuyv[:, :, 0])
    np.testing.assert_array_equal(yuyv_to(yuyv, 10, 6, "mono8"), yuyv[:, :, 0])
    np.testing.assert_array_equal(studio_to_full(np.array([16, 235, 0, 255], np.uint8)),
                                  [0, 255, 0, 255])


def test_padded_lines() -> None:
    width, height, stride = 6, 3, 16
    rows = [bytes([10 * r + c for c in range(width)]) + b"\xee" * (stride - width)
            for r in range(height)]
    buffer = bytearray(b"".join(rows))
    view = grey_view(memoryview(buffer), width, height, stride)
    assert view.shape == (3, 6)
    assert view[2, 5] == 25 and not view.flags.writeable
    assert np.shares_memory(view, np.frombuffer(buffer, np.uint8))
    yuyv_rows = [bytes([100 + r, 128] * width) + b"\x00" * 4 for r in range(height)]
    mono = yuyv_to(b"".join(yuyv_rows), width, height, "mono8", bytesperline=2 * width + 4)
    np.testing.assert_array_equal(mono[:, 0], [100, 101, 102])
    with pytest.raises(ValueError):
        grey_view(b"\x00" * 10, width, height, stride)


def numbered_frame(rows: int = 12, cols: int = 5, colour: bool = False) -> np.ndarray:
    frame = np.repeat(np.arange(rows, dtype=np.uint8)[:, None], cols, axis=1)
    return np.stack([frame, frame + 100, frame + 200], axis=2) if colour else frame


@pytest.mark.parametrize("mode", [FIELD_INTERLACED, FIELD_INTERLACED_TB, FIELD_INTERLACED_BT])
@pytest.mark.parametrize("colour", [False, True])
def test_interleaved_split_and_weave_round_trip(mode: int, colour: bool) -> None:
    frame = numbered_frame(colour=colour)
    top, bottom = split_fields(frame, mode)
    np.testing.assert_array_equal(top[:, 0, 0] if colour else top[:, 0], [0, 2, 4, 6, 8, 10])
    np.testing.assert_array_equal(bottom[:, 0, 0] if colour else bottom[:, 0],
                                  [1, 3, 5, 7, 9, 11])
    np.testing.assert_array_equal(weave(top, bottom), frame)


def test_sequential_buffers() -> None:
    frame = numbered_frame()
    top, bottom = frame[0::2], frame[1::2]
    seq_tb = np.concatenate([top, bottom])          # top field first in memory
    seq_bt = np.concatenate([bottom, top])          # bottom field first in memory
    for buffer, mode in ((seq_tb, FIELD_SEQ_TB), (seq_bt, FIELD_SEQ_BT)):
        got_top, got_bottom = split_fields(buffer, mode)
        np.testing.assert_array_equal(got_top, top)
        np.testing.assert_array_equal(got_bottom, bottom)
        np.testing.assert_array_equal(weave(got_top, got_bottom), frame)
    # the same bytes read with the wrong order swap the fields
    wrong_top, _ = split_fields(seq_tb, FIELD_SEQ_BT)
    np.testing.assert_array_equal(wrong_top, bottom)
    with pytest.raises(ValueError):
        split_fields(frame, FIELD_NONE)


def smooth_frame(rows: int = 576, cols: int = 16) -> np.ndarray:
    r = np.arange(rows, dtype=np.float64)[:, None]
    c = np.arange(cols, dtype=np.float64)[None, :]
    return 128 + 80 * np.sin(2 * np.pi * r / 300.0) + 10 * np.cos(2 * np.pi * c / 16)


def test_bob_puts_each_field_at_its_true_rows() -> None:
    frame = numbered_frame(rows=10, cols=3)
    top, bottom = split_fields(frame, FIELD_INTERLACED)
    bob_top, bob_bottom = bob(top, "top"), bob(bottom, FIELD_BOTTOM)
    np.testing.assert_array_equal(bob_top[0::2], frame[0::2])
    np.testing.assert_array_equal(bob_bottom[1::2], frame[1::2])
    # the rows in between are interpolated: on a ramp, exact (rounded half up)
    np.testing.assert_array_equal(bob_top[1:-1, 0], np.arange(1, 9))
    np.testing.assert_array_equal(bob_bottom[1:, 0], np.arange(1, 10))
    assert bob_top[-1, 0] == 8 and bob_bottom[0, 0] == 1     # edge rows repeat
    assert bob(top, FIELD_TOP).shape == (10, 3)


def test_bob_from_either_field_agrees_on_a_smooth_static_scene() -> None:
    frame = smooth_frame()
    top, bottom = split_fields(frame, FIELD_INTERLACED)
    for dtype, tolerance in ((np.float32, 0.1), (np.uint8, 1)):
        a = bob(top.astype(dtype), "top")[1:-1].astype(np.float64)
        b = bob(bottom.astype(dtype), "bottom")[1:-1].astype(np.float64)
        assert np.abs(a - b).max() <= tolerance
        assert np.abs(a - frame[1:-1]).max() <= tolerance + 0.5
    colour = np.stack([frame, frame, frame], axis=2).astype(np.uint8)
    t, b3 = split_fields(colour, FIELD_INTERLACED)
    diff = bob(t, "top")[1:-1].astype(int) - bob(b3, "bottom")[1:-1].astype(int)
    assert np.abs(diff).max() <= 1


def test_plain_line_doubling_is_half_a_line_off() -> None:
    """On a vertical ramp (value = row), np.repeat of a field is half a line below (top) or
    above (bottom) the truth, a line apart; bob is exact on both."""
    rows = 576
    frame = np.repeat(np.arange(rows, dtype=np.float32)[:, None], 4, axis=1)
    top, bottom = split_fields(frame, FIELD_INTERLACED)
    inner = slice(2, rows - 2)
    repeat_top = np.repeat(top, 2, axis=0)
    repeat_bottom = np.repeat(bottom, 2, axis=0)
    assert (frame - repeat_top)[inner].mean() == pytest.approx(0.5)
    assert (frame - repeat_bottom)[inner].mean() == pytest.approx(-0.5)
    assert (repeat_bottom - repeat_top)[inner].mean() == pytest.approx(1.0)
    np.testing.assert_allclose(bob(top, "top")[inner], frame[inner])
    np.testing.assert_allclose(bob(bottom, "bottom")[inner], frame[inner])
    with pytest.raises(ValueError):
        bob(top, "left")
