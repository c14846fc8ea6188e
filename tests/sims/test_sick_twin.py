"""SICK session against its twin over a real pseudo-terminal: start-up, variants, faults."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
import pytest

from drivers.errors import DriverError, ProtocolError
from drivers.sick import protocol as p
from drivers.sick.session import SickSession, SickSettings
from drivers.transport.serial import SerialPort, SerialSettings
from sims.faults import FaultPlan
from sims.pty_line import PtyLine
from sims.serial_twin import SimClock
from sims.sick_twin import LMS200, PLS101, SickTwin
from sims.world import Pose2D, ScriptedPath, World

# A wall 2 m in front of the scanner (its forward = world +y), a reflector strip on it.
SCENE = World([[-5.0, 2.0, -0.5, 2.0], [-0.5, 2.0, 0.5, 2.0], [0.5, 2.0, 5.0, 2.0]],
              reflective=[False, True, False])
FORWARD = Pose2D(0.0, 0.0, math.pi / 2)
FAST = dict(boot_timeout_s=3.0, reply_timeout_s=0.5, mode_timeout_s=1.0, config_timeout_s=2.0)


@pytest.fixture
def scanner(tmp_path):
    made = []

    def make(model=LMS200, settings=None, boot_s=0.0, parity="N", world=SCENE, mount=FORWARD,
             clock=None, **twin_attrs):
        line = PtyLine(str(tmp_path / f"lidar{len(made)}"))
        twin = SickTwin("lidar", line, model, world, mount, clock,
                        faults=FaultPlan(garbage_on_plug=False))
        twin.boot_s = boot_s
        for key, value in twin_attrs.items():
            setattr(twin, key, value)
        twin.start()
        settings = settings or SickSettings(**FAST)
        session = SickSession(SerialPort(line.link_path, SerialSettings(9600, 8, parity, 1)),
                              settings, "lidar")
        made.append((twin, session))
        return twin, session

    yield make
    for twin, session in made:
        session.close()
        twin.close()


def scans(session, n, timeout=10.0):
    out = []
    deadline = time.monotonic() + timeout
    while len(out) < n:
        assert time.monotonic() < deadline, f"only {len(out)} scans"
        out += [m.value for m in session.poll()]
    return out


def sent_indices(twin, readings):
    """Where each reading is among the scans the twin streamed (``twin.sent_scans``), found
    by its values, not by its stamp, which says when the driver read it and so how busy the
    machine was."""
    sent = list(twin.sent_scans)
    index = [twin.sent_index(reading.ranges, sent) for reading in readings]
    assert None not in index, index
    return sent, index


def assert_stamped_as_sent(twin, session, reading, scan):
    """The driver's stamp of a scan: its final byte's arrival less what the twin's mirror
    and wire put between that scan's first ray and its final byte on time (to the
    nanosecond: a model error of even one byte's 20 us would show); and never before the
    twin sent it. How late it is after that is the machine's (bench/timing_figures.py)."""
    on_time = scan.due_ns - scan.first_ray_ns + scan.telegram_bytes * twin.byte_time_s * 1e9
    assert reading.receive_mono_ns - reading.stamp_mono_ns == pytest.approx(on_time, abs=2)
    # (the twin writes 1 ms of bytes at a time; the driver dates bytes back at the byte rate)
    assert reading.stamp_mono_ns > scan.first_ray_ns - 1.5e6


def test_full_start_up_to_500k_continuous(scanner):
    twin, session = scanner(boot_s=0.5)   # opened while the scanner still boots
    session.open()
    assert session.device_type.startswith("LMS200")
    assert twin.baudrate == 500000 and session.baud == 500000
    # power-on waited out, request mode first, baud, variant, read-backs, continuous
    order = [c for c in twin.requests if c != p.ERRORS]
    assert order[:2] == [p.MODE, p.MODE] and p.VARIANT in order
    assert {p.DEVICE_TYPE, p.STATUS, p.READ_CONFIG} <= set(order) and twin.mode == p.CONTINUOUS
    got = scans(session, 20)
    assert all(len(s.ranges) == 361 for s in got)
    # 180 deg / 0.5 deg interlaced: complete scans at 37.5 Hz, every one the twin sent at
    # 500 kBd read, stamped with its first ray (the twin skips a scan only if its thread
    # was preempted past one: a machine's figure)
    sent, index = sent_indices(twin, got)
    assert index == list(range(index[0], index[0] + 20))
    for reading, i in zip(got, index, strict=True):
        assert_stamped_as_sent(twin, session, reading, sent[i])
    firsts = np.diff([sent[i].first_ray_ns for i in index]) / (2 / 75 * 1e9)
    assert np.all(np.abs(firsts - np.round(firsts)) < 1e-6) and np.all(np.round(firsts) >= 1)
    s = got[-1]
    assert s.angle_min == 0.0 and s.angle_increment == pytest.approx(math.radians(0.5))
    assert s.scan_time == pytest.approx(2 / 75)
    assert s.time_increment == pytest.approx(0.5 / 360 / 75)


def test_a_scan_matches_the_world(scanner):
    twin, session = scanner()
    session.open()
    scan = scans(session, 3)[-1]
    theta = np.radians(np.arange(361) * 0.5)
    truth = SCENE.raycast(FORWARD, theta - math.pi / 2, 80.0)
    reflector = np.zeros(361, bool)
    reflector[(np.abs(2.0 / np.tan(theta[1:-1])) <= 0.5).nonzero()[0] + 1] = True
    finite = np.isfinite(truth) & ~reflector & (truth < 8.0)
    err = np.abs(scan.ranges[finite] - truth[finite])
    assert np.percentile(err, 99) < 0.02            # +-15 mm noise, 1 mm counts
    assert np.all(np.isnan(scan.ranges[reflector]))  # dazzled by the reflector: NaN
    assert scan.dazzled == reflector.sum()
    beyond = ~np.isfinite(truth) | (truth >= 8.0)   # nothing there, or past the 8 m mm range
    assert np.all(scan.ranges[beyond] == np.inf)


@pytest.mark.parametrize(("baud", "cdeg"), [(500000, 50), (500000, 100), (38400, 100)])
def test_first_ray_stamp(scanner, baud, cdeg):
    twin, session = scanner(settings=SickSettings(baud=baud, resolution_cdeg=cdeg, **FAST))
    session.open()
    got = scans(session, 6, timeout=20)
    # the twin's mirror schedule says when each scan's first ray was measured; the driver
    # only knows when the last byte arrived and the wire time at the current baud
    sent, index = sent_indices(twin, got[1:])
    for reading, i in zip(got[1:], index, strict=True):
        assert_stamped_as_sent(twin, session, reading, sent[i])


# --- each value at its own instant of the sweep ------------------------------------------
MOUNT = Pose2D(0.1, 0.0, 0.0)       # 0.1 m ahead of the turning centre, looking forward
WINDOW_S = 0.5e-3                   # the twin's bound: a value is the world within 0.5 ms
EDGE_M = 0.1                        # a post's edge between two casts: 1.5 m against >= 4 m


def picket_room(yaw_rate: float) -> World:
    """An 8 m x 8 m room, the robot turning on the spot at its centre at ``yaw_rate``
    [rad/s] (a 1 um leg between half turns), a ring of 72 posts around it: tangential
    segments 2.2 deg wide every 5 deg at 1.5 m, so 144 edges where the range steps from
    1.5 m to the walls (4 - 5.7 m) and every bearing shift of an edge past a ray shows."""
    walls = [[-4.0, -4.0, 4.0, -4.0], [4.0, -4.0, 4.0, 4.0], [4.0, 4.0, -4.0, 4.0],
             [-4.0, 4.0, -4.0, -4.0]]
    half = 1.5 * math.tan(math.radians(1.1))
    posts = []
    for bearing in np.radians(np.arange(0, 360, 5)):
        c, s = math.cos(bearing), math.sin(bearing)
        posts.append([1.5 * c + half * s, 1.5 * s - half * c, 1.5 * c - half * s,
                      1.5 * s + half * c])
    return World(walls + posts, path=ScriptedPath([(0.0, 0.0), (0.0, 1e-6)], speed_m_s=1.0,
                                                  yaw_rate_rad_s=yaw_rate))


def ray_instants(first_s: float, angle: int, cdeg: int) -> np.ndarray:
    """World time [s] of each value, worked out here from the LMS2xx's mirror: 75 Hz, 1 deg
    steps a revolution, an interlaced scan's revolution r measuring the values k = r mod R."""
    revolutions = 100 // cdeg
    k = np.arange((angle * 100) // cdeg + 1)
    return first_s + k * (cdeg / 100 / 360 / 75) + (k % revolutions) / 75


def swept(world: World, ranges: np.ndarray, first_s: float, angle: int,
          cdeg: int) -> tuple[int, int, int]:
    """How ``ranges`` [m] of a scan whose first ray was at world time ``first_s`` compare
    with the world: (values that are not the world within the twin's 0.5 ms of their own
    instant, 6 sigma of noise allowed; values an edge moved past since the first ray;
    values of a cast at the first ray's instant that fail the first check)."""
    theta = np.radians((180 - angle) / 2 + np.arange(len(ranges)) * cdeg / 100) - math.pi / 2
    casts = np.array([[world.raycast(world.sensor_pose(MOUNT, t), [a], 80.0, t=t)[0]
                       for t in (tk - WINDOW_S, tk, tk + WINDOW_S)]
                      for tk, a in zip(ray_instants(first_s, angle, cdeg), theta,
                                       strict=True)])
    lo, hi = casts.min(axis=1) - 0.03, casts.max(axis=1) + 0.03
    at_first = world.raycast(world.sensor_pose(MOUNT, first_s), theta, 80.0, t=first_s)
    return (int(np.count_nonzero((ranges < lo) | (ranges > hi))),
            int(np.count_nonzero(np.abs(ranges - at_first) > EDGE_M)),
            int(np.count_nonzero((at_first < lo) | (at_first > hi))))


# (variant, yaw rate, edges shifted past a ray at least): the built-in loop turns at 0.3
# rad/s: 13 mrad over a 100 deg / 0.25 deg scan's 4 revolutions (3 ray spacings), 6 mrad
# over 180 / 0.5; one 180 / 1 deg revolution turns 2 mrad at that rate, so it turns faster
SWEPT = [((100, 25), 0.3, 30), ((180, 50), 0.3, 12), ((180, 100), 1.5, 8)]


@pytest.mark.parametrize(("variant", "yaw_rate", "min_shifted"), SWEPT)
def test_each_value_is_measured_at_its_own_instant(tmp_path, variant, yaw_rate, min_shifted):
    world = picket_room(yaw_rate)
    twin = SickTwin("lidar", PtyLine(str(tmp_path / "lidar")), LMS200, world, MOUNT,
                    SimClock(0))
    try:
        twin.variant = variant
        for first_s in (0.5, 3.25, 7.0):
            raw = twin.scan_values(int(first_s * 1e9))
            assert raw.max() < p.FIRST_SPECIAL   # every ray hits a post or a wall
            outside, shifted, single = swept(world, raw * 0.001, first_s, *variant)
            assert outside == 0
            assert shifted >= min_shifted and single >= min_shifted, (shifted, single)
    finally:
        twin.close()


@pytest.mark.parametrize(("variant", "yaw_rate", "min_shifted"), SWEPT[1:])
def test_driver_stamps_deskew_a_swept_scan(scanner, variant, yaw_rate, min_shifted):
    """Through the driver over the pty: the ranges are the swept world, and the stamp,
    ``time_increment`` and the interlace the resolution implies give each value's instant."""
    angle, cdeg = variant
    world, clock = picket_room(yaw_rate), SimClock()
    twin, session = scanner(settings=SickSettings(angle_deg=angle, resolution_cdeg=cdeg, **FAST),
                            world=world, mount=MOUNT, clock=clock)
    session.open()
    got = scans(session, 6)[1:]
    sent, index = sent_indices(twin, got)
    for s, i in zip(got, index, strict=True):
        first_ns = sent[i].first_ray_ns
        assert_stamped_as_sent(twin, session, s, sent[i])
        # the scan is the world swept from its first ray on
        outside, shifted, single = swept(world, s.ranges.astype(np.float64),
                                         clock.world_time(first_ns), angle, cdeg)
        assert outside == 0
        assert shifted >= min_shifted and single >= min_shifted, (shifted, single)
        truth = ray_instants(clock.world_time(first_ns), angle, cdeg)
        k = np.arange(len(s.ranges))
        revolutions = round(math.radians(1.0) / s.angle_increment)
        deskewed = clock.world_time(s.stamp_mono_ns) + k * s.time_increment \
            + (k % revolutions) / 75
        error = deskewed - truth
        assert np.ptp(error) < 1e-6          # exact but for the stamp's constant error
        if revolutions > 1:                  # time_increment alone misses the revolutions
            assert np.max(np.abs(error - (k % revolutions) / 75 - error[0])) > 0.013


@pytest.mark.parametrize(("angle", "cdeg", "n"), [(100, 25, 401), (100, 100, 101), (180, 100, 181)])
def test_variants(scanner, angle, cdeg, n):
    twin, session = scanner(settings=SickSettings(angle_deg=angle, resolution_cdeg=cdeg, **FAST))
    session.open()
    got = scans(session, 3)
    assert all(len(s.ranges) == n for s in got)
    assert got[0].angle_min == pytest.approx(math.radians((180 - angle) / 2))
    assert twin.variant == (angle, cdeg)


def test_unit_change_through_installation_mode(scanner):
    twin, session = scanner(settings=SickSettings(unit_m=0.01, **FAST))
    session.open()
    assert twin.config.unit_m == 0.01 and p.WRITE_CONFIG in twin.requests
    scan = scans(session, 2)[-1]
    assert scan.ranges[100] == pytest.approx(2.0 / math.sin(math.radians(50)), abs=0.03)
    assert np.isnan(scan.ranges[180])      # the reflector straight ahead dazzles
    assert scan.range_max == pytest.approx(80.0)


def test_wrong_password_is_refused(scanner):
    twin, session = scanner(settings=SickSettings(unit_m=0.01, password=b"WRONG_PW", **FAST))
    with pytest.raises(ProtocolError, match="password"):
        session.open()


def test_request_mode(scanner):
    twin, session = scanner(settings=SickSettings(continuous=False, **FAST))
    session.open()
    got = scans(session, 3)
    assert len(got[0].ranges) == 361 and twin.mode == p.ON_REQUEST
    assert twin.requests.count(p.REQUEST_SCAN) == 3


def test_baud_probe_finds_a_scanner_left_at_another_rate(scanner):
    twin, session = scanner(settings=SickSettings(baud=38400, **FAST), boot_s=0.0)
    twin.set_line(19200)          # as a previous run left it (no power cycle since)
    session.open()
    assert session.counters.probes >= 1 and twin.baudrate == 38400 and session.baud == 38400
    assert scans(session, 2)
    assert twin.lost_input_bytes > 0   # what it sent at the wrong rate was framing garbage


def test_low_baud_skips_scans(scanner):
    twin, session = scanner(settings=SickSettings(baud=38400, angle_deg=180,
                                                  resolution_cdeg=100, **FAST))
    session.open()
    got = scans(session, 6, timeout=20)
    period = np.median(np.diff([s.stamp_mono_ns for s in got])) / 1e9
    # 372 bytes take 96.9 ms at 38400: the next complete scan after that, 8 mirror turns
    assert period == pytest.approx(8 / 75, rel=0.1)
    assert twin.scans_skipped >= 5 * 7


def test_pls_variant_of_the_same_code(scanner):
    settings = SickSettings(variant="pls", baud=38400, unit_m=0.01, password=p.PASSWORD_PLS,
                            bits_per_byte=11, max_range_m=50.0, **FAST)
    twin, session = scanner(model=PLS101, settings=settings, parity="E")
    session.open()
    assert twin.baudrate == 38400 and p.VARIANT not in twin.requests
    scan = scans(session, 2)[-1]
    assert len(scan.ranges) == 361
    assert scan.ranges[100] == pytest.approx(2.0 / math.sin(math.radians(50)), abs=0.07)


@pytest.mark.parametrize(("fault", "evidence"), [
    ("nak", lambda s: s.counters.naks == 2 and s.counters.retries >= 2),
    ("drop_reply", lambda s: s.counters.retries >= 2),
    ("bad_crc", lambda s: s.framer.stats.bad_crc == 2 and s.counters.retries >= 2),
    ("garbage", lambda s: s.framer.stats.junk_bytes >= 16),
])
def test_start_up_survives_faults(scanner, fault, evidence):
    twin, session = scanner()
    twin.faults.inject(fault, 2)
    session.open()
    assert twin.faults.injected[fault] == 2
    assert scans(session, 3)
    assert evidence(session), session.counters


@pytest.mark.parametrize("fault", ["bad_crc", "garbage", "truncate"])
def test_streaming_faults_cost_one_scan_each(scanner, fault):
    twin, session = scanner()
    session.open()
    last = scans(session, 3)[-1]
    twin.faults.inject(fault, 3)
    got = scans(session, 12)
    assert twin.faults.injected[fault] == 3
    f = session.framer.stats
    bad = f.bad_crc + f.truncated + f.bad_header
    if fault == "garbage":
        assert bad == 0 and f.junk_bytes >= 24    # garbage before a frame costs no scan
    else:
        # damaged scans back to back make one resync (the dead window of the first covers
        # the next), so 1 to 3 counted bad frames
        assert 1 <= bad <= 3
    assert session.counters.naks == 0             # no fake NAKs out of the dead frames
    assert all(len(s.ranges) == 361 for s in got)
    # of the scans the twin sent from the last good one on, exactly the damaged ones are lost
    _, index = sent_indices(twin, [last, *got])
    assert index == sorted(index)
    lost = index[-1] - index[0] + 1 - len(index)
    assert lost == (0 if fault == "garbage" else 3)


def reopen_until_streaming(session, timeout=15.0):
    """What the supervisor does after an error: close, reopen (re-probing), stream."""
    deadline = time.monotonic() + timeout
    while True:
        session.close()
        try:
            session.open()
            return scans(session, 2)
        except DriverError:
            assert time.monotonic() < deadline, "never recovered"


@pytest.mark.parametrize("event", ["stall", "power_cycle", "unplug"])
def test_silence_is_detected_and_recovered(scanner, event):
    twin, session = scanner()
    session.open()
    scans(session, 2)
    if event == "stall":
        twin.silence(1.0)
    elif event == "power_cycle":
        twin.power_cycle()
    else:
        twin.unplug(replug_after_s=0.5)
    with pytest.raises(DriverError):
        scans(session, 1000, timeout=10)
    assert reopen_until_streaming(session)
    assert twin.baudrate == 500000


def test_pls_settings_are_checked_against_the_status(scanner):
    settings = replace(SickSettings(variant="pls", baud=38400, unit_m=0.01,
                                    password=p.PASSWORD_PLS, bits_per_byte=11, **FAST),
                       angle_deg=100, resolution_cdeg=100)
    twin, session = scanner(settings=settings, model=PLS101, parity="E")
    with pytest.raises(ProtocolError, match="status reports variant 180"):
        session.open()
