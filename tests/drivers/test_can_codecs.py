"""Gray code, unwrapping and raw CAN encoder frames (can-encoders.md section 8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.can.gray import gray_decode, gray_decode_array, gray_encode, gray_encode_array
from drivers.can.position import Unwrapper, counts_to_radians, split_turns
from drivers.can.raw_frame import RawEncoderCodec, RawLayout
from drivers.errors import DriverError, ProtocolError

# --- Gray code -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "g"), [(2, 0b11), (3, 0b10), (7, 0b100), (8, 0b1100), (4095, 0x800), (4096, 0x1800)]
)
def test_gray_reference_examples(n: int, g: int) -> None:
    assert gray_encode(n) == g
    assert gray_decode(g) == n


def test_gray_round_trip_13_bits_scalar_and_vectorised_agree() -> None:
    n = np.arange(1 << 13, dtype=np.uint64)
    g = gray_encode_array(n)
    assert g.dtype == np.uint64
    assert [gray_encode(int(v)) for v in n] == g.tolist()
    assert np.array_equal(gray_decode_array(g), n)
    assert [gray_decode(int(v)) for v in g] == n.tolist()
    assert len(set(g.tolist())) == 1 << 13          # a permutation of 0..8191
    assert int(g.max()) < 1 << 13


def test_gray_neighbours_differ_in_exactly_one_bit_including_the_wrap() -> None:
    g = gray_encode_array(np.arange(1 << 13, dtype=np.uint64))
    diff = g ^ np.roll(g, -1)                       # last pair: 8191 -> 0
    assert [bin(int(d)).count("1") for d in diff] == [1] * (1 << 13)
    assert gray_encode(8191) ^ gray_encode(0) == 1 << 12


@given(st.integers(min_value=0, max_value=(1 << 64) - 1))
def test_gray_round_trip_64_bits(n: int) -> None:
    assert gray_decode(gray_encode(n)) == n
    assert int(gray_decode_array([gray_encode(n)])[0]) == n


def test_gray_rejects_out_of_range() -> None:
    with pytest.raises(ValueError):
        gray_encode(-1)
    with pytest.raises(ValueError):
        gray_decode(1 << 64)


# --- unwrapping ------------------------------------------------------------------------


def test_unwrap_reference_checks_16_bit() -> None:
    r = 1 << 16
    u = Unwrapper(r)
    assert u.feed(0xFFFE) == 0xFFFE
    assert u.feed(0x0002) == 0xFFFE + 4
    assert u.wraps == 1
    u = Unwrapper(r)
    u.feed(r - 3)
    assert u.feed(5) - (r - 3) == 8
    u = Unwrapper(r)
    u.feed(0x0002)
    assert u.feed(0xFFFE) == 2 - 4
    assert u.wraps == 1


@pytest.mark.parametrize("bits", [16, 32])
def test_unwrap_both_directions(bits: int) -> None:
    r = 1 << bits
    u = Unwrapper(r)
    true = r - 10
    u.feed(true % r)
    for step in [7] * 10 + [-9] * 20 + [9] * 20:    # forwards across, back, forwards again
        true += step
        assert u.feed(true % r) == true
    assert u.wraps == 3
    assert u.jumps == 0


def test_unwrap_half_range_counts_backwards() -> None:
    u = Unwrapper(16)
    u.feed(0)
    assert u.feed(8) == -8                          # d = R/2 is taken as -R/2
    assert u.feed(1) == -7 - 8                      # 8 -> 1: d = 9 mod 16 -> -7


def test_unwrap_rejects_jump_and_keeps_state() -> None:
    u = Unwrapper(1 << 16, max_step=100)
    u.feed(1000)
    assert u.feed(1050) == 1050
    assert u.feed(30000) is None                    # implausible between two frames
    assert (u.jumps, u.total) == (1, 1050)
    assert u.feed(1100) == 1100                     # continues from the kept state
    assert u.feed(0xFFFF) is None                   # -1101: still a jump, not a wrap
    assert u.jumps == 2 and u.wraps == 0
    assert u.feed(1400) is None                     # +300 after one rejected frame: > 2 x 100
    assert u.feed(1350) == 1350                     # +250 after two: <= 3 x 100, accepted
    assert u.feed(1500) is None                     # the allowance is back to one frame's
    u.reset()
    assert (u.total, u.jumps, u.wraps) == (0, 0, 0)
    assert u.feed(30000) == 30000                   # the first frame after reset initialises


def test_unwrap_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        Unwrapper(1)
    with pytest.raises(ValueError):
        Unwrapper(16, max_step=-1)


def test_split_turns_and_radians() -> None:
    assert split_turns(0xABC123, 13) == (1374, 291)
    assert split_turns(-1, 13) == (-1, 8191)
    assert counts_to_radians(1000, 1000) == pytest.approx(2 * math.pi)
    assert counts_to_radians(-250, 1000) == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError):
        counts_to_radians(1, 0)


# --- raw frame layout ------------------------------------------------------------------


def test_layout_golden_little_endian() -> None:
    layout = RawLayout(0x181, offset=2, width=4)
    assert layout.extract(bytes.fromhex("0000785634120000")) == 0x12345678
    assert layout.insert(0x12345678) == bytes.fromhex("0000785634120000")
    assert layout.matches(0x181) and not layout.matches(0x181, extended=True)


def test_layout_golden_big_endian_extended() -> None:
    layout = RawLayout(0x18FF_0A01, extended=True, offset=1, width=3, byte_order="big", dlc=4)
    assert layout.extract(bytes.fromhex("AA123456")) == 0x123456
    assert layout.insert(0x123456) == bytes.fromhex("00123456")


def test_layout_short_frame_and_wrong_dlc() -> None:
    layout = RawLayout(0x181, offset=2, width=4)
    with pytest.raises(ProtocolError, match="too short"):
        layout.extract(bytes(5))
    assert layout.extract(bytes(6)) == 0
    fixed = RawLayout(0x181, offset=0, width=2, dlc=8)
    with pytest.raises(ProtocolError, match="expected DLC 8"):
        fixed.extract(bytes(6))
    assert issubclass(ProtocolError, DriverError)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"can_id": 0x800},
        {"can_id": 0x2000_0000, "extended": True},
        {"can_id": -1},
        {"can_id": 1, "width": 0},
        {"can_id": 1, "width": 9},
        {"can_id": 1, "offset": 5, "width": 4},
        {"can_id": 1, "offset": -1},
        {"can_id": 1, "byte_order": "middle"},
        {"can_id": 1, "offset": 2, "width": 4, "dlc": 5},
        {"can_id": 1, "dlc": 9},
    ],
)
def test_layout_validation(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        RawLayout(**kwargs)


def test_layout_insert_rejects_value_too_wide() -> None:
    with pytest.raises(ValueError):
        RawLayout(1, width=2).insert(0x10000)
    with pytest.raises(ValueError):
        RawLayout(1, offset=4, width=4).insert(1, data_len=6)


@st.composite
def layouts_and_values(draw: st.DrawFn) -> tuple[RawLayout, int, int]:
    width = draw(st.integers(1, 8))
    offset = draw(st.integers(0, 8 - width))
    dlc = draw(st.none() | st.integers(offset + width, 8))
    layout = RawLayout(
        can_id=draw(st.integers(0, 0x7FF)),
        offset=offset,
        width=width,
        byte_order=draw(st.sampled_from(["little", "big"])),
        dlc=dlc,
    )
    data_len = dlc if dlc is not None else draw(st.integers(offset + width, 8))
    return layout, draw(st.integers(0, (1 << (8 * width)) - 1)), data_len


@given(layouts_and_values())
def test_layout_insert_extract_round_trip(case: tuple[RawLayout, int, int]) -> None:
    layout, value, data_len = case
    data = layout.insert(value, data_len)
    assert len(data) == data_len
    assert layout.extract(data) == value


# --- codec -----------------------------------------------------------------------------


def test_codec_gray_multi_turn_reference() -> None:
    codec = RawEncoderCodec("gray", single_turn_bits=13, multi_turn_bits=12)
    assert codec.modulus == 0x2000000 and codec.counts_per_rev == 8192
    position = codec.decode(gray_encode(0xABC123))
    assert position == 0xABC123
    assert split_turns(position, 13) == (1374, 291)


@given(st.integers(1, 64), st.data())
def test_codec_gray_decodes_as_gray_decode_at_every_width(bits: int, data) -> None:
    single = min(bits, 32)
    codec = RawEncoderCodec("gray", single_turn_bits=single, multi_turn_bits=bits - single)
    value = data.draw(st.integers(0, (1 << bits) - 1))
    assert codec.decode(value) == gray_decode(value)
    assert codec.decode(gray_encode(value)) == value


def test_codec_masks_to_code_width() -> None:
    gray = RawEncoderCodec("gray", single_turn_bits=13, multi_turn_bits=12)
    assert gray.decode(0xFE00_0000 | gray_encode(0xABC123)) == 0xABC123
    binary = RawEncoderCodec("binary", single_turn_bits=4, multi_turn_bits=0)
    assert binary.decode(0xF7) == 7 and binary.modulus == 16
    quad = RawEncoderCodec("quadrature", counter_bits=16)
    assert quad.decode(0x1_2345) == 0x2345
    assert quad.modulus == 1 << 16 and quad.counts_per_rev is None


def test_codec_rejects_bad_arguments() -> None:
    for args in [("absolute",), ("quadrature", 0), ("quadrature", 65), ("gray", 32, 0, 1),
                 ("binary", 32, 40, 25)]:
        with pytest.raises(ValueError):
            RawEncoderCodec(*args)


def test_frame_to_continuous_position_through_a_wrap() -> None:
    layout = RawLayout(0x181, offset=0, width=4)
    codec = RawEncoderCodec("quadrature", counter_bits=16)
    u = Unwrapper(codec.modulus, max_step=2000)
    totals = [u.feed(codec.decode(layout.extract(layout.insert(c % (1 << 16)))))
              for c in range(65000, 67000, 500)]
    assert totals == list(range(65000, 67000, 500))
    assert u.wraps == 1
