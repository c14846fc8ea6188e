"""SRF02 codec: command bytes, replies, device-side parser, interpretation."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.reading import RangeStatus
from drivers.sonar import srf02
from drivers.sonar.sound import round_trip_from_distance
from drivers.sonar.srf02_session import interpret


def test_command_codes_follow_the_corrected_table():
    # sonar.md section 1: 0x53 inches and 0x54 cm auto-transmit; 0x5D version; 0x5E range
    assert (srf02.RANGE_IN, srf02.RANGE_CM, srf02.RANGE_US) == (0x50, 0x51, 0x52)
    assert (srf02.RANGE_IN_TX, srf02.RANGE_CM_TX) == (0x53, 0x54)
    assert (srf02.FAKE_IN, srf02.FAKE_CM, srf02.FAKE_US) == (0x56, 0x57, 0x58)
    assert (srf02.GET_VERSION, srf02.GET_RANGE) == (0x5D, 0x5E)


@pytest.mark.parametrize(("address", "command", "wire"), [
    (0, 0x51, b"\x00\x51"), (15, 0x5E, b"\x0f\x5e"), (3, 0x5D, b"\x03\x5d")])
def test_encode_command(address, command, wire):
    assert srf02.encode_command(address, command) == wire


@pytest.mark.parametrize("address", [-1, 16, 0x70])
def test_bad_address_is_refused(address):
    with pytest.raises(ValueError, match="address"):
        srf02.encode_command(address, 0x51)


def test_range_reply_is_big_endian():
    assert srf02.decode_range(b"\x01\x2c") == 300
    assert srf02.encode_range(300) == b"\x01\x2c"
    assert srf02.encode_range(70000) == b"\xff\xff"
    with pytest.raises(ValueError):
        srf02.decode_range(b"\x01")


def test_parser_reads_pairs_and_resynchronises():
    parser = srf02.CommandParser()
    assert parser.feed(b"\x00\x51\x02\x5e") == [srf02.Command(0, 0x51), srf02.Command(2, 0x5E)]
    assert parser.feed(b"\xff\x00\x5e") == [srf02.Command(0, 0x5E)]
    assert parser.junk_bytes == 1
    # a lost command byte: two addresses in a row, the newer wins
    assert parser.feed(b"\x00\x01\x5d") == [srf02.Command(1, 0x5D)]
    assert parser.junk_bytes == 2


def test_parser_random_splits():
    rng = random.Random(3)
    commands = [srf02.Command(rng.randrange(16), rng.choice([0x51, 0x5D, 0x5E]))
                for _ in range(200)]
    stream = b"".join(srf02.encode_command(c.address, c.command) for c in commands)
    parser = srf02.CommandParser()
    got = []
    i = 0
    while i < len(stream):
        j = i + rng.randint(1, 5)
        got += parser.feed(stream[i:j])
        i = j
    assert got == commands


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_parser_never_raises(data):
    parser = srf02.CommandParser()
    commands = parser.feed(data)
    assert len(commands) * 2 + parser.junk_bytes <= len(data)
    assert all(0 <= c.address <= 15 and c.command >= 0x50 for c in commands)


def test_microseconds_are_converted_with_the_air_temperature():
    for temperature in (0.0, 20.0, 40.0):
        counts = round(round_trip_from_distance(1.5, temperature) * 1e6)
        distance, status = interpret(srf02.UNITS["us"], counts, temperature)
        assert status is RangeStatus.GOOD
        assert distance == pytest.approx(1.5, abs=0.001)


def test_centimetres_are_rescaled_from_58_us_per_cm():
    unit = srf02.UNITS["cm"]
    assert unit.assumed_c == pytest.approx(344.83, abs=0.01)
    distance, _ = interpret(unit, 150, 0.0)
    assert distance == pytest.approx(1.50 * 331.30 / 344.83, rel=1e-3)


def test_zero_is_no_echo_and_short_is_too_near():
    assert interpret(srf02.UNITS["us"], 0, 20.0) == (math.inf, RangeStatus.NO_RETURN)
    assert interpret(srf02.UNITS["cm"], 16, 20.0)[1] is RangeStatus.TOO_NEAR
