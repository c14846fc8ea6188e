"""Driver against twin over a real pseudo-terminal: the driver cannot tell it from hardware."""

from __future__ import annotations

import math
import os
import time

import pytest

from drivers.errors import DeviceNotFound, TransportError
from drivers.reading import RangeStatus
from drivers.sonar.maxbotix import MODELS
from drivers.sonar.maxbotix_session import SETTINGS as MAXBOTIX_SETTINGS
from drivers.sonar.maxbotix_session import MaxbotixSession
from drivers.sonar.srf02_session import SETTINGS as SRF02_SETTINGS
from drivers.sonar.srf02_session import Srf02LineSession, Srf02Sensor
from drivers.transport.serial import SerialPort, SerialSettings
from sims.faults import FaultPlan
from sims.maxbotix_twin import MaxbotixTwin
from sims.pty_line import PtyLine
from sims.sonar_physics import Beam, true_range
from sims.srf02_twin import Srf02Twin
from sims.world import Pose2D, World

# A robot standing still 2 m in front of a wall, in a 10 m wide corridor.
WALL = World.from_polygons([[(3.0, -5.0), (3.0, 5.0)]], air_temperature_c=20.0)
QUIET = Beam(Pose2D(1.0, 0.0, 0.0), math.radians(30), 7.0, noise_m=0.0, noise_rel=0.0)


def collect(session, n: int, timeout: float = 5.0) -> list:
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        out += session.poll()
    assert len(out) >= n, f"only {len(out)} of {n} measurements"
    return out


@pytest.fixture
def maxbotix_pair(tmp_path):
    made = []

    def make(model="LV", world=WALL, beam=QUIET, faults=None, temperature=20.0,
             settings=MAXBOTIX_SETTINGS):
        line = PtyLine(str(tmp_path / f"sonar{len(made)}"))
        twin = MaxbotixTwin("sonar", line, MODELS[model], world, beam,
                            faults=faults or FaultPlan(garbage_on_plug=False))
        twin.start()
        session = MaxbotixSession(SerialPort(line.link_path, settings), MODELS[model], "sonar",
                                  lambda: temperature)
        made.append((twin, session))
        return twin, session

    yield make
    for twin, session in made:
        session.close()
        twin.close()


def burst_of(bursts, reading):
    """Index of the twin's burst a reading's stamp is within half a cycle after (49 ms: a
    reading read that late on a busy machine could be either), None if none."""
    found = [i for i, b in enumerate(bursts) if -1e6 <= reading.stamp_mono_ns - b < 24.5e6]
    return found[0] if len(found) == 1 else None


def test_lv_readings_match_the_world_and_the_rate(maxbotix_pair):
    twin, session = maxbotix_pair("LV")
    session.open()
    readings = [m.value for m in collect(session, 12)]
    expected = true_range(WALL, QUIET, 0.0)
    assert expected == pytest.approx(2.0)
    for reading in readings:
        assert reading.status is RangeStatus.GOOD
        assert reading.raw_unit == "in"
        assert reading.range_m == pytest.approx(2.0, abs=0.0254)
    # one reading per burst of the twin (a burst every 49 ms, unless its thread stalled a
    # whole cycle), none lost, none twice
    bursts = [b for b, _ in twin.bursts]
    index = [burst_of(bursts, r) for r in readings]
    assert index == list(range(index[0], index[0] + len(readings)))


def test_stamps_are_the_burst_time_not_the_receive_time(maxbotix_pair):
    twin, session = maxbotix_pair("LV")
    session.open()
    readings = [m.value for m in collect(session, 10)]
    bursts = [b for b, _ in twin.bursts]
    for reading in readings[2:]:
        assert reading.receive_mono_ns - reading.stamp_mono_ns > 45e6   # ~49.5 ms later
        # each stamp names its burst: the wake-up latency of the reading thread adds to it
        # (how much is the machine's: bench/timing_figures.py), the frame's 49.5 ms do not
        assert burst_of(bursts, reading) is not None


def test_temperature_correction_recovers_true_range(maxbotix_pair):
    hot = World(WALL.segments, air_temperature_c=35.0)
    twin, right = maxbotix_pair("XL", world=hot, temperature=35.0)
    right.open()
    good = [m.value.range_m for m in collect(right, 5)]
    assert all(r == pytest.approx(2.0, abs=0.011) for r in good)
    twin2, wrong = maxbotix_pair("XL", world=hot, temperature=20.0)
    wrong.open()
    biased = [m.value.range_m for m in collect(wrong, 5)]
    # assuming 20 C in 35 C air under-reads by c(20)/c(35): about 2.5 %
    assert all(r == pytest.approx(2.0 * 343.21 / 351.99, abs=0.011) for r in biased)


def test_hr_model_banner_then_mm_readings(maxbotix_pair):
    twin, session = maxbotix_pair("HRLV")
    session.open()
    readings = [m.value for m in collect(session, 3)]
    assert all(r.raw_unit == "mm" and r.range_m == pytest.approx(2.0, abs=0.002)
               for r in readings)
    assert session.decoder.stats.bad_frames == 0


def test_no_target_and_too_near(maxbotix_pair):
    empty = World([[0.0, 100.0, 1.0, 100.0]])
    twin, session = maxbotix_pair("LV", world=empty)
    session.open()
    assert all(m.value.status is RangeStatus.NO_RETURN and m.value.range_m == math.inf
               for m in collect(session, 3))
    close = World.from_polygons([[(1.05, -1.0), (1.05, 1.0)]])
    twin2, near = maxbotix_pair("LV", world=close)
    near.open()
    assert all(m.value.range_m == -math.inf for m in collect(near, 3))


@pytest.mark.parametrize("fault", ["stray", "drop_cr", "truncate", "garbage"])
def test_line_faults_are_counted_and_the_next_frame_arrives(maxbotix_pair, fault):
    twin, session = maxbotix_pair("LV")
    session.open()
    collect(session, 2)
    twin.faults.inject(fault, 3)
    readings = collect(session, 6)
    assert twin.faults.injected[fault] == 3
    stats = session.decoder.stats
    assert stats.bad_frames + stats.junk_bytes >= 3 if fault != "drop_cr" else stats.bad_frames >= 3
    assert all(m.value.range_m == pytest.approx(2.0, abs=0.0254) for m in readings)


def test_unplug_then_replug(maxbotix_pair):
    twin, session = maxbotix_pair("LV")
    session.open()
    collect(session, 2)
    twin.unplug()
    with pytest.raises(TransportError):
        for _ in range(20):
            session.poll()
    session.close()
    assert not os.path.exists(twin.line.link_path)
    with pytest.raises(DeviceNotFound):
        session.open()
    twin.replug()
    session.open()
    assert collect(session, 3, timeout=5.0)


def test_silence_then_recovery(maxbotix_pair):
    twin, session = maxbotix_pair("LV")
    session.open()
    collect(session, 2)
    twin.silence(0.3)
    start = time.monotonic()
    quiet = []
    while time.monotonic() - start < 0.25:
        quiet += session.poll()
    assert len(quiet) <= 1
    assert collect(session, 3)


def test_wrong_baud_gives_garbage_not_readings(maxbotix_pair):
    twin, session = maxbotix_pair("LV", settings=SerialSettings(19200))
    session.open()
    deadline = time.monotonic() + 0.6
    got = []
    while time.monotonic() < deadline:
        got += session.poll()
    assert twin.garbled_bytes > 0
    assert len(got) <= 1   # random bytes may very rarely form a frame
    assert session.decoder.stats.junk_bytes > 0


@pytest.fixture
def srf02_line(tmp_path):
    line = PtyLine(str(tmp_path / "srf02"))
    beams = {1: QUIET, 2: Beam(Pose2D(1.0, 0.0, math.pi / 2), math.radians(30), 6.0, 0.0, 0.0)}
    side = World.from_polygons([[(3.0, -5.0), (3.0, 5.0)], [(-5.0, 2.5), (5.0, 2.5)]])
    twin = Srf02Twin("srf02", line, beams, side, faults=FaultPlan(garbage_on_plug=False))
    twin.start()
    yield twin
    twin.close()


def test_srf02_line_answers_each_address(srf02_line):
    sensors = [Srf02Sensor(1, "a", "us"), Srf02Sensor(2, "b", "cm"),
               Srf02Sensor(3, "absent", "us")]
    session = Srf02LineSession(SerialPort(srf02_line.line.link_path, SRF02_SETTINGS), sensors,
                               lambda: 20.0)
    session.open()
    try:
        assert session.versions == {1: 6, 2: 6, 3: None}
        readings = collect(session, 6)
        by = {}
        for m in readings:
            by.setdefault(m.channel, []).append(m.value)
        assert all(r.range_m == pytest.approx(2.0, abs=0.003) for r in by["a"])
        assert all(r.range_m == pytest.approx(2.5, abs=0.02) for r in by["b"])
        assert "absent" not in by
        assert session.stats("absent").timeouts >= 2
        assert session.stats("a").frames >= 2
    finally:
        session.close()


def test_srf02_get_range_too_early_is_ignored(srf02_line):
    session = Srf02LineSession(SerialPort(srf02_line.line.link_path, SRF02_SETTINGS),
                               [Srf02Sensor(1, "a")], lambda: 20.0, ranging_time_s=0.01)
    session.open()
    try:
        # the get-range 10 ms after the range command finds the sensor still ranging
        assert session.poll() == []
        assert session.stats("a").timeouts == 1
        assert srf02_line.ignored_commands >= 1
    finally:
        session.close()


def test_srf02_auto_transmit(srf02_line):
    session = Srf02LineSession(SerialPort(srf02_line.line.link_path, SRF02_SETTINGS),
                               [Srf02Sensor(1, "a", "cm", auto=True)], lambda: 20.0)
    session.open()
    try:
        readings = collect(session, 3)
        assert all(m.value.raw_unit == "cm" and m.value.range_m == pytest.approx(2.0, abs=0.02)
                   for m in readings)
    finally:
        session.close()


@pytest.mark.parametrize("fault", ["stray", "truncate", "garbage"])
def test_srf02_line_faults_are_counted_and_polling_goes_on(srf02_line, fault):
    session = Srf02LineSession(SerialPort(srf02_line.line.link_path, SRF02_SETTINGS),
                               [Srf02Sensor(1, "a")], lambda: 20.0)
    session.open()
    try:
        collect(session, 2)
        srf02_line.faults.inject(fault, 2)
        readings = collect(session, 4)
        stats = session.stats("a")
        assert srf02_line.faults.injected[fault] == 2
        assert stats.timeouts + stats.bad_frames >= 2
        # corrupted replies are skipped, never published as wrong ranges
        assert all(m.value.range_m == pytest.approx(2.0, abs=0.003) for m in readings)
    finally:
        session.close()


def test_drop_cr_on_a_binary_reply_keeps_the_reply():
    plan = FaultPlan()
    plan.inject("drop_cr")
    assert plan.apply(b"\x01\x2c", b"") == b"\x01\x2c"


def test_a_twin_refuses_to_replace_a_real_file(tmp_path):
    precious = tmp_path / "ttyUSB0"
    precious.write_text("not a pty")
    with pytest.raises(FileExistsError):
        PtyLine(str(precious))
    assert precious.read_text() == "not a pty"


def test_the_lv_twin_keeps_its_49_ms_period(maxbotix_pair):
    twin, session = maxbotix_pair("LV")
    session.open()
    collect(session, 2)
    collect(session, 20)
    bursts = sorted(b for b, _ in twin.bursts)
    intervals = sorted((b - a) / 1e9 for a, b in zip(bursts, bursts[1:], strict=False))
    # the schedule, not the host: the median interval (a host stall of one period or more
    # makes the twin skip cycles, as a real sensor keeps its own clock)
    assert intervals[len(intervals) // 2] == pytest.approx(0.049, abs=0.0005)
    assert sum(abs(i - 0.049) < 0.002 for i in intervals) >= 0.8 * len(intervals)
