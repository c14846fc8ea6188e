"""MaxBotix codec: golden bytes, resynchronisation, random splits, fuzzing."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.reading import RangeStatus
from drivers.sonar.maxbotix import HR_BANNER, MODELS, MaxbotixDecoder, encode
from drivers.sonar.maxbotix_session import interpret
from drivers.sonar.sound import speed_of_sound

LV, XL, HRLV, HRXL = (MODELS[m] for m in ("LV", "XL", "HRLV", "HRXL"))


@pytest.mark.parametrize(("model", "wire", "value"), [
    (LV, b"R015\r", 15),          # sonar.md: LV inches, 3 digits
    (XL, b"R123\r", 123),         # XL cm
    (HRLV, b"R0480\r", 480),      # HR mm, 4 digits
    (HRXL, b"R9999\r", 9999),     # HRXL no target
    (HRXL, b"R0480 \r", 480),     # HRUSB: space before CR
])
def test_golden_frames_decode(model, wire, value):
    decoder = MaxbotixDecoder(model)
    assert [f.value for f in decoder.feed(wire)] == [value]
    assert decoder.stats.frames == 1
    assert decoder.stats.bad_frames == decoder.stats.junk_bytes == 0


@pytest.mark.parametrize(("model", "value", "wire"), [
    (LV, 15, b"R015\r"), (LV, 255, b"R255\r"), (XL, 765, b"R765\r"), (HRLV, 480, b"R0480\r"),
])
def test_golden_frames_encode(model, value, wire):
    assert encode(model, value) == wire


def test_frame_lengths_and_wire_time():
    # sonar.md: 5-byte frame about 5.2 ms, 6-byte about 6.25 ms at 9600 8N1
    assert LV.frame_length * 10 / 9600 == pytest.approx(0.0052, abs=1e-4)
    assert HRLV.frame_length * 10 / 9600 == pytest.approx(0.00625, abs=1e-4)


def test_stray_ff_bytes_are_counted_and_skipped():
    decoder = MaxbotixDecoder(LV)
    frames = decoder.feed(b"\xffR015\r\xff\xffR016\r")
    assert [f.value for f in frames] == [15, 16]
    assert decoder.stats.junk_bytes == 3
    assert decoder.stats.bad_frames == 0


def test_lost_cr_counts_a_bad_frame_and_keeps_the_next():
    decoder = MaxbotixDecoder(LV)
    assert [f.value for f in decoder.feed(b"R015R016\r")] == [16]
    assert decoder.stats.bad_frames == 1


def test_too_many_digits_is_a_bad_frame():
    decoder = MaxbotixDecoder(LV)
    assert decoder.feed(b"R0155\rR020\r")[0].value == 20
    assert decoder.stats.bad_frames == 1


def test_short_frame_is_bad():
    decoder = MaxbotixDecoder(HRLV)
    assert [f.value for f in decoder.feed(b"R048\rR0481\r")] == [481]
    assert decoder.stats.bad_frames == 1


def test_hr_banner_is_skipped_without_bad_frames():
    decoder = MaxbotixDecoder(HRXL)
    banner = b"".join(line.encode() + b"\r" for line in HR_BANNER)
    frames = decoder.feed(banner + b"R1234\r")
    assert [f.value for f in frames] == [1234]
    assert decoder.stats.bad_frames == 0
    assert decoder.stats.junk_bytes > 0


def test_reset_discards_a_partial_frame():
    decoder = MaxbotixDecoder(LV)
    assert decoder.feed(b"R01") == []
    decoder.reset()
    assert decoder.feed(b"5\rR016\r")[0].value == 16
    assert decoder.stats.bad_frames == 1


def test_offsets_point_past_each_cr():
    decoder = MaxbotixDecoder(LV)
    frames = decoder.feed_with_offsets(b"xR015\rR016\r\xff")
    assert [(f.value, end) for f, end in frames] == [(15, 6), (16, 11)]


def _noisy_stream(rng: random.Random, model, n: int) -> tuple[bytes, list[int]]:
    out = bytearray()
    values = []
    for _ in range(n):
        if rng.random() < 0.2:
            out += b"\xff"
        value = rng.randrange(model.min_value, model.no_target_value + 1)
        values.append(value)
        out += encode(model, value)
    return bytes(out), values


@pytest.mark.parametrize("model", [LV, XL, HRLV, HRXL])
def test_random_splits_give_the_same_frames(model):
    rng = random.Random(7)
    stream, values = _noisy_stream(rng, model, 300)
    for _ in range(20):
        decoder = MaxbotixDecoder(model)
        got = []
        i = 0
        while i < len(stream):
            j = i + rng.randint(1, 9)
            got += [f.value for f in decoder.feed(stream[i:j])]
            i = j
        assert got == values
        assert decoder.stats.bad_frames == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.sampled_from(sorted(MODELS)))
def test_arbitrary_bytes_never_raise_and_are_counted(data, model_name):
    decoder = MaxbotixDecoder(MODELS[model_name])
    frames = decoder.feed(data)
    assert decoder.stats.frames == len(frames)
    # every byte is part of a frame, junk, or a counted bad frame
    accounted = (len(frames) * MODELS[model_name].frame_length + decoder.stats.junk_bytes
                 + decoder.stats.bad_frames * (MODELS[model_name].frame_length + 1))
    assert accounted + MODELS[model_name].frame_length + 1 >= len(data)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(6, 255))
def test_a_good_frame_after_garbage_is_always_decoded(garbage, value):
    decoder = MaxbotixDecoder(LV)
    frames = decoder.feed(garbage + encode(LV, value))
    assert frames and frames[-1].value == value


def test_interpret_maps_sentinels_to_rep117():
    assert interpret(LV, 6, 20.0) == (-math.inf, RangeStatus.TOO_NEAR)
    assert interpret(LV, 255, 20.0) == (math.inf, RangeStatus.NO_RETURN)
    value, status = interpret(LV, 5, 20.0)
    assert math.isnan(value) and status is RangeStatus.INVALID
    assert interpret(HRXL, 9999, 20.0)[1] is RangeStatus.NO_RETURN
    assert interpret(HRXL, 500, 20.0)[1] is RangeStatus.TOO_NEAR


def test_uncompensated_models_are_corrected_for_temperature():
    # LV assumes 147 us/in = 345.58 m/s; at 0 C sound is slower, so true range is shorter.
    distance, status = interpret(LV, 100, 0.0)
    assert status is RangeStatus.GOOD
    assert distance == pytest.approx(100 * 0.0254 * speed_of_sound(0.0) / 345.578, rel=1e-4)
    assert distance < 2.54


def test_compensated_models_are_left_alone():
    assert interpret(HRLV, 1234, 0.0)[0] == pytest.approx(1.234)
    assert interpret(HRLV, 1234, 40.0)[0] == pytest.approx(1.234)


def test_latency_model_of_lv():
    # sent in the last 4.7 ms of the 49 ms cycle, 5.2 ms on the wire
    assert LV.latency_s(10 / 9600) == pytest.approx(0.049 - 0.0047 + 5 * 10 / 9600)


def test_stray_ff_inside_a_frame_is_dropped_not_the_frame():
    decoder = MaxbotixDecoder(LV)
    assert [f.value for f in decoder.feed(b"R0\xff15\r")] == [15]
    assert decoder.stats.junk_bytes == 1 and decoder.stats.bad_frames == 0


def test_hrlv_4999_and_5000_are_no_return():
    assert interpret(HRLV, 4999, 20.0)[1] is RangeStatus.NO_RETURN
    assert interpret(HRLV, 5000, 20.0)[1] is RangeStatus.NO_RETURN
    assert interpret(HRLV, 4998, 20.0)[1] is RangeStatus.GOOD
    assert interpret(HRLV, 5001, 20.0)[1] is RangeStatus.INVALID


def test_published_limits_follow_the_temperature_correction():
    from drivers.sonar.maxbotix_session import range_limits

    low, high = range_limits(LV, 40.0)
    value, status = interpret(LV, 254, 40.0)
    assert status is RangeStatus.GOOD and low < value <= high
    assert range_limits(HRLV, 40.0) == (HRLV.min_range_m, HRLV.max_range_m)
