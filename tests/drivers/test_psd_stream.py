"""The buffered PSD session against the ti-ads7950 IIO twin: windows, background, faults."""

import math
import os
import random
import threading
import time

import pytest

from drivers.adc.iio import IioAdc
from drivers.errors import TransportError
from drivers.gpio import GpioLine
from drivers.psd.position import DarkCurrent, Triangulation
from drivers.psd.psd_session import PsdSensor, PsdStatus
from drivers.psd.psd_stream import MAX_BLOCK_S, PsdStreamSession
from sims.analog import AnalogInputs
from sims.iio_tree import FakeIioDevice
from sims.psd_physics import PsdHead
from sims.world import Pose2D, World
from tests.conftest import SharedClock

GEOMETRY = Triangulation(baseline_m=0.08, focal_length_m=0.025, psd_offset_m=0.0033)
L = 0.006
R = 470e3
TRIGGER = "percept-1khz"


def _gpio(root, n):
    path = f"{root}/gpio{n}/value"
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write("0\n")

    def on():
        with open(path, "rb") as f:
            return f.read(1) == b"1"

    return path, on


class ClockStop(threading.Event):
    """A session's stop event whose waits pass on the shared clock."""

    def __init__(self, clock):
        super().__init__()
        self.clock = clock
        self.waits = []

    def wait(self, timeout=None):
        self.waits.append(timeout)
        self.clock.sleep(timeout)
        return self.is_set()


class Rig:
    """Two PSD heads (walls at 1.5 m ahead and 0.8 m behind) on one ADS7950 twin; with
    ``clock`` (a :class:`SharedClock`) the twin and the sessions run on it, without it the
    twin's thread and the sessions on CLOCK_MONOTONIC."""

    def __init__(self, tmp, ambient_a=0.0, pulsed=(True, True), ambient_drift_a_per_s=0.0,
                 clock=None):
        self.clock = clock
        self.pins = AnalogInputs(seed=2)
        self.world = World([[1.5, -5.0, 1.5, 5.0], [-0.8, -5.0, -0.8, 5.0]])
        self.fake = FakeIioDevice(f"{tmp}/sys", f"{tmp}/dev", self.pins, template="ads7950",
                                  trigger=TRIGGER, clock=clock)
        if clock is not None:
            clock.twins.append(self.fake)
        self.heads, self.sensors = [], []
        for k, yaw in enumerate((0.0, 180.0)):
            path, on = _gpio(f"{tmp}/gpio", 17 + k)
            head = PsdHead(self.world, Pose2D.from_degrees(0, 0, yaw), GEOMETRY, length_m=L,
                           transimpedance_ohm=R, ambient_a=ambient_a, emitter_on=on,
                           seed=10 + k, start_mono_ns=0)
            if ambient_drift_a_per_s:
                base = ambient_a
                start_ns = clock() if clock is not None else time.monotonic_ns()
                head_ref = head

                def drifting(mono_ns, electrode, head=head_ref, base=base, start_ns=start_ns):
                    # a slow swing, 3 s a period, at most ambient_drift_a_per_s steep
                    swing = ambient_drift_a_per_s * 3.0 / math.tau
                    phase = math.tau * (mono_ns - start_ns) / 3e9   # steepest at the start
                    head.ambient_a = base + swing * (1 + math.sin(phase))
                    return head.electrode_volts(electrode, mono_ns)

                self.pins.connect(2 * k, lambda t, d=drifting: d(t, 1))
                self.pins.connect(2 * k + 1, lambda t, d=drifting: d(t, 2))
            else:
                self.pins.connect(2 * k, head.source(1))
                self.pins.connect(2 * k + 1, head.source(2))
            self.heads.append(head)
            self.sensors.append(PsdSensor(
                f"psd{k}", f"voltage{2 * k}", f"voltage{2 * k + 1}", L, R, DarkCurrent(),
                20e-9, 1e-6, GEOMETRY, GpioLine(path) if pulsed[k] else None))
        self.adc = IioAdc("ads7950", iio_root=f"{tmp}/sys", dev_dir=f"{tmp}/dev",
                          trigger=TRIGGER)

    def __enter__(self):
        self.fake.start()
        return self

    def __exit__(self, *exc):
        self.fake.close()

    def session(self, rate_hz=50.0, scan_rate=1000.0, together=False, **kwargs):
        if self.clock is not None:
            kwargs = {"sleep": self.clock.sleep, "clock": self.clock, **kwargs}
        return PsdStreamSession(self.adc, self.sensors, rate_hz, 0.0003, scan_rate,
                                together=together, **{"stop": threading.Event(), **kwargs})


def _measure(rig, n_each, sleep=None, **kwargs):
    """Open a session on ``rig`` (waiting with ``sleep`` if given), collect ``n_each``
    readings per head, close it."""
    session = rig.session(**kwargs)
    if sleep is not None:
        session.sleep = sleep
    session.open()
    try:
        return session, _collect(session, n_each)
    finally:
        session.close()


def _collect(session, n_each):
    got = {s.name: [] for s in session.sensors}
    for _ in range(20 * n_each * len(got)):
        for m in session.poll():
            got[m.channel].append(m.value)
        if all(len(v) >= n_each for v in got.values()):
            break
    return got


def _polls(session, n):
    """``n`` polls (cycles) of ``session``: the readings per head."""
    got = {s.name: [] for s in session.sensors}
    for _ in range(n):
        for m in session.poll():
            got[m.channel].append(m.value)
    return got


def _ranges_right(got, rel=0.01):
    for name, truth in (("psd0", 1.5), ("psd1", 0.8)):
        for r in got[name]:
            assert r.status is PsdStatus.OK, (name, r)
            assert r.range_m == pytest.approx(truth, rel=rel), (name, r)


def test_two_pulsed_heads_range_their_walls_through_one_stream(tmp_path):
    with Rig(tmp_path, clock=SharedClock()) as rig:
        session = rig.session()
        session.open()
        try:
            got = _polls(session, 11)
        finally:
            session.close()
    # cycle 0's pulses are measured when cycle 1's all-off window closes: ten cycles
    for name in ("psd0", "psd1"):
        readings = got[name]
        assert len(readings) == 10, (name, session.stats(name))
        assert all(r.pulsed for r in readings)
        stamps = [r.stamp_mono_ns for r in readings]
        # stamped at the mean scan of each pulse: a cycle (50 Hz) apart, every one
        assert {b - a for a, b in zip(stamps, stamps[1:], strict=False)} == {20_000_000}
        assert session.stats(name).extra["bad_windows"] == 0
    _ranges_right(got)
    assert not rig.fake.errors and rig.fake.dropped_scans == 0
    # the emitters are off after close
    assert not rig.heads[0].emitter_on() and not rig.heads[1].emitter_on()


def test_wake_ups_late_by_up_to_3_ms_cost_no_reading(tmp_path):
    # Every wake-up late by 0-3 ms at random (a busy thread beside the session, a loaded
    # machine): a window loses at most 3 ms of its 6.17, more than half is left, and every
    # cycle is measured. How late the wake-ups are on a machine is bench/timing_figures.py's
    # figure (beside a busy thread, Python's 5 ms hand-off of the interpreter made them late
    # at every slot boundary and the session measured nothing; the daemon's 0.25 ms,
    # acquisition.threads, set for the tests by tests/conftest.py).
    clock, rng = SharedClock(), random.Random(7)
    with Rig(tmp_path, clock=clock) as rig:
        session, got = _measure(rig, 10, lambda s: clock.sleep(s + rng.uniform(0.0, 0.003)))
    for name in ("psd0", "psd1"):
        assert len(got[name]) == 10
        extra = session.stats(name).extra
        assert (extra["bad_windows"], extra["overruns"]) == (0, 0)
    _ranges_right(got)


# A wake-up late by ``late_s`` at the slot boundary that opens ``slot`` of cycle 3 (slots of
# 6.67 ms at 50 Hz with two heads; a window is the slot less 0.5 ms of guard, used when it
# lasted at least half that, 3.08 ms): (bad windows of psd0, of psd1, overruns).
LATE_WAKE_UPS = [
    (1, 0.003, (0, 0, 0)),       # psd0's pulse 3 ms short: still long enough
    (1, 0.004, (1, 0, 0)),       # 4 ms short: psd0's cycle 3 skipped, psd1's measured
    (2, 0.004, (0, 1, 0)),       # the same for psd1
    (0, 0.004, (2, 2, 0)),       # an all-off window squeezed: the background after cycle 2
                                 # and before cycle 3, for both heads
    (1, 0.010, (0, 0, 1)),       # later than the slot: the schedule restarts from the
                                 # wake-up, psd0's pulse whole (the all-off window before it
                                 # 10 ms longer)
]


@pytest.mark.parametrize(("slot", "late_s", "expected"), LATE_WAKE_UPS)
def test_a_late_wake_up_squeezes_one_window_which_is_skipped_and_counted(tmp_path, slot,
                                                                         late_s, expected):
    clock = SharedClock()
    with Rig(tmp_path, clock=clock) as rig:
        session = rig.session()
        boundaries = []

        def sleep(seconds):
            # the wait before the boundary into (cycle, slot) = next of the session's
            nxt = (session._slot + 1) % session.slots
            cycle = session._cycle + (nxt == 0)
            boundaries.append((cycle, nxt))
            clock.sleep(seconds + (late_s if (cycle, nxt) == (3, slot) else 0.0))

        session.sleep = sleep
        session.open()
        try:
            got = _polls(session, 11)
        finally:
            session.close()
    assert (3, slot) in boundaries
    stats = [session.stats(name).extra for name in ("psd0", "psd1")]
    assert (stats[0]["bad_windows"], stats[1]["bad_windows"], stats[0]["overruns"]) == expected
    assert stats[1]["overruns"] == stats[0]["overruns"]
    # every cycle gives each head a reading or a counted skip; none is wrong
    assert [len(got["psd0"]), len(got["psd1"])] == [10 - expected[0], 10 - expected[1]]
    _ranges_right(got)


def test_heads_that_cannot_see_each_other_pulse_together(tmp_path):
    clock = SharedClock()
    with Rig(tmp_path, clock=clock) as rig:
        levels = []

        def sleep(seconds):
            levels.append((rig.heads[0].emitter_on(), rig.heads[1].emitter_on()))
            clock.sleep(seconds)

        session, got = _measure(rig, 6, sleep, together=True)
    assert session.slots == 2
    assert set(levels) == {(False, False), (True, True)}
    for name in ("psd0", "psd1"):
        assert len(got[name]) == 6 and session.stats(name).extra["bad_windows"] == 0
    _ranges_right(got)


def test_strong_and_drifting_ambient_light_is_cancelled(tmp_path):
    # ambient light of 2-7.7 uA, up to 4x the signal at 1.5 m, swinging at up to 6 uA a
    # second (a cloud passing): a background taken ~13 ms before the pulse would be up to 4 %
    # of the signal off
    clock = SharedClock()
    with Rig(tmp_path, ambient_a=2e-6, ambient_drift_a_per_s=6e-6, clock=clock) as rig:
        session, got = _measure(rig, 8)
    for name in ("psd0", "psd1"):
        assert len(got[name]) == 8
        assert all(r.background_a > 1.9e-6 for r in got[name])
    _ranges_right(got, rel=0.015)


def test_continuous_head_beside_a_pulsed_one(tmp_path):
    with Rig(tmp_path, pulsed=(True, False), clock=SharedClock()) as rig:
        rig.heads[1].emitter_on = lambda: True          # always lit
        session = rig.session()
        assert session.slots == 2
        session.open()
        try:
            got = _collect(session, 5)
        finally:
            session.close()
    assert all(r.pulsed for r in got["psd0"]) and not any(r.pulsed for r in got["psd1"])
    assert got["psd1"][-1].range_m == pytest.approx(0.8, rel=0.02)


def test_stuck_channel_makes_the_measurement_saturated(tmp_path):
    with Rig(tmp_path, clock=SharedClock()) as rig:
        rig.pins.stick(1, 5.0)                          # electrode 2 of psd0 at the rail
        session, got = _measure(rig, 4)
    assert all(r.status is PsdStatus.SATURATED and math.isnan(r.position_m)
               for r in got["psd0"])
    assert all(r.status is PsdStatus.OK for r in got["psd1"])
    assert session.stats("psd0").extra["saturated"] >= 4


def test_buffer_switched_off_behind_our_back_is_a_transport_error(tmp_path):
    # on the real clock: the twin's thread sees the write and stops the capture
    with Rig(tmp_path) as rig:
        session = rig.session()
        session.open()
        try:
            _collect(session, 2)
            with open(f"{rig.fake.path}/buffer0/enable", "w") as f:
                f.write("0\n")
            with pytest.raises(TransportError, match="switched off"):
                for _ in range(500):
                    session.poll()
        finally:
            session.close()


def test_late_wake_ups_restart_the_schedule_and_give_no_wrong_range(tmp_path):
    clock = SharedClock()
    with Rig(tmp_path, clock=clock) as rig:
        calls = [0]

        def late_sleep(seconds):
            calls[0] += 1
            # every seventh wait overshoots by 1.2 to 1.7 slots (6.7 ms at 50 Hz, 3 slots)
            extra = (0.008 + 0.0015 * (calls[0] % 3)) if calls[0] % 7 == 0 else 0.0
            clock.sleep(seconds + extra)

        session, got = _measure(rig, 12, late_sleep)
    # each of them restarts the schedule (overruns), and leaves every window whole
    assert session.stats("psd0").extra["overruns"] == calls[0] // 7 > 0
    for name in ("psd0", "psd1"):
        assert len(got[name]) == 12 and session.stats(name).extra["bad_windows"] == 0
    _ranges_right(got)


def test_scans_lost_to_a_full_kernel_buffer_are_not_a_measurement(tmp_path):
    with Rig(tmp_path, clock=SharedClock()) as rig:
        rig.adc.buffer_length = 8          # 20 scans a cycle: most of each cycle is lost
        session = rig.session()
        session.open()
        try:
            got = _polls(session, 30)
        finally:
            session.close()
    assert rig.fake.dropped_scans > 0
    # the kernel keeps the eight oldest scans of a cycle, all in its all-off window: every
    # pulse window is empty, no reading is made of what is left
    assert got == {"psd0": [], "psd1": []}
    assert [session.stats(name).extra["bad_windows"] for name in ("psd0", "psd1")] == [29, 29]


def test_a_stream_without_kernel_stamps_is_refused(tmp_path):
    from drivers.errors import UnsupportedSetting

    with Rig(tmp_path) as rig:
        rig.adc.stream_stamped = lambda: False
        session = rig.session()
        with pytest.raises(UnsupportedSetting, match="no timestamp"):
            session.open()
    assert not rig.heads[0].emitter_on()


def test_the_emitters_duty_cycle_follows_pulse_s(tmp_path):
    clock = SharedClock()
    with Rig(tmp_path, clock=clock) as rig:
        session = rig.session(pulse_s=0.004)
        assert session.slot_ns == [12_000_000, 4_000_000, 4_000_000]
        session.open()
        try:
            got = _collect(session, 5)
        finally:
            session.close()
    for name in ("psd0", "psd1"):
        assert len(got[name]) == 5
    _ranges_right(got)


def test_a_slow_cycle_does_not_block_the_supervisor(tmp_path):
    # at 0.5 Hz a cycle is 2 s: poll comes back (empty) after at most MAX_BLOCK_S meanwhile,
    # for the supervisor's heartbeat, and the cycle goes on
    clock = SharedClock()
    with Rig(tmp_path, clock=clock) as rig:
        rig.adc.buffer_length = 8192       # the daemon sizes it: four cycles' scans
        stop = ClockStop(clock)
        session = rig.session(rate_hz=0.5, stop=stop)
        session.open()
        blocked, got = [], []
        try:
            while len(got) < 2:
                start = clock()
                got += session.poll()
                blocked.append(clock() - start)
                assert len(blocked) < 100
        finally:
            session.close()
    # the first pulses are measured when the second cycle's all-off window closes: 2.67 s
    assert sum(blocked) == pytest.approx(2e9 + session.slot_ns[0], abs=1e6)
    assert max(blocked) <= MAX_BLOCK_S * 1e9 and len(blocked) >= 11
    assert all(m.value.status is PsdStatus.OK for m in got)
