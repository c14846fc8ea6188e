"""Figures the tests leave to the machine: how late the daemon's threads wake on this machine
and what that costs, where the tests make lateness on purpose (on a clock they move) and
assert exact behaviour.

* PSD session beside a busy thread: a buffered PSD session (two pulsed heads on one ti-ads7950
  twin, 50 Hz, three slots of 6.7 ms), the twin's thread and a CPU-bound thread in one
  process, as in the daemon; over ``CYCLES`` cycles: how late each slot boundary's wake-up
  was (p50, p99, max), the cycles measured and skipped (a window squeezed under half its
  length), the schedule restarts (a wake-up a slot late); alone, beside the busy thread with
  the daemon's hand-off of the interpreter (``acquisition.threads``, 0.25 ms), and with
  Python's default 5 ms. Baseline: the session alone. Target: beside the busy thread at
  0.25 ms, >= 95 % of the cycles measured (at 5 ms it measured none: the reason for the
  daemon's setting). tests/drivers/test_psd_stream.py asserts what a given lateness costs.
* SICK first-ray stamps: an LMS200 twin streaming 180 deg / 0.5 deg at 500 kBd over a pty,
  read by the driver (``SickSession``) in this process: how far each scan's stamp is after
  its first ray (p50, p99, max), alone and beside a busy thread. The driver only knows
  when the final byte arrived: the figure is how late the reader thread gets it.
  tests/sims/test_sick_twin.py asserts the stamp model to the nanosecond (the final byte's
  arrival less mirror and wire time) and that no stamp precedes its scan. Target: p50
  < 2 ms (was asserted in the test).
* MaxBotix LV stamps: an LV twin on a pty read by ``MaxbotixSession``: how far each
  reading's stamp is after the twin's burst, alone and beside a busy thread (the driver
  stamps the final byte's arrival less the frame's known 49.5 ms). tests/sims/
  test_sonar_twins.py asserts one reading per burst and that no stamp is a receive time.
  Target: p50 < 3 ms (was asserted in the test).

Run: ``python -m bench.timing_figures`` (figures vary with what else the machine runs).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from acquisition.threads import SWITCH_INTERVAL_S  # noqa: E402
from bench.common import percentile  # noqa: E402
from drivers.adc.iio import IioAdc  # noqa: E402
from drivers.gpio import GpioLine  # noqa: E402
from drivers.psd.position import DarkCurrent, Triangulation  # noqa: E402
from drivers.psd.psd_session import PsdSensor  # noqa: E402
from drivers.psd.psd_stream import PsdStreamSession  # noqa: E402
from sims.analog import AnalogInputs  # noqa: E402
from sims.iio_tree import FakeIioDevice  # noqa: E402
from sims.psd_physics import PsdHead  # noqa: E402
from sims.world import Pose2D, World  # noqa: E402

CYCLES = 250
SICK_SCANS = 150
SONAR_READINGS = 60
GEOMETRY = Triangulation(baseline_m=0.08, focal_length_m=0.025, psd_offset_m=0.0033)
TRIGGER = "percept-1khz"



class BusyThread:
    """A CPU-bound thread beside the code measured (a frame being converted, a busy twin):
    :meth:`start` it (or not, for the baseline), :meth:`stop` it."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _spin(self) -> None:
        while not self._stop.is_set():
            sum(range(1000))

    def start(self, busy: bool) -> None:
        if busy:
            self._thread = threading.Thread(target=self._spin, daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


def _gpio(root: str, n: int) -> tuple[str, object]:
    path = f"{root}/gpio{n}/value"
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write("0\n")

    def on() -> bool:
        with open(path, "rb") as f:
            return f.read(1) == b"1"

    return path, on


def psd_cycles(tmp: str, busy: bool, switch_s: float) -> dict:
    """One session over ``CYCLES`` cycles: wake-up lateness [ms] and the counters."""
    spinner = BusyThread()
    previous = sys.getswitchinterval()
    sys.setswitchinterval(switch_s)

    pins = AnalogInputs(seed=2)
    world = World([[1.5, -5.0, 1.5, 5.0], [-0.8, -5.0, -0.8, 5.0]])
    fake = FakeIioDevice(f"{tmp}/sys", f"{tmp}/dev", pins, template="ads7950", trigger=TRIGGER)
    sensors = []
    for k, yaw in enumerate((0.0, 180.0)):
        path, on = _gpio(f"{tmp}/gpio", 17 + k)
        head = PsdHead(world, Pose2D.from_degrees(0, 0, yaw), GEOMETRY, length_m=0.006,
                       transimpedance_ohm=470e3, emitter_on=on, seed=10 + k, start_mono_ns=0)
        pins.connect(2 * k, head.source(1))
        pins.connect(2 * k + 1, head.source(2))
        sensors.append(PsdSensor(f"psd{k}", f"voltage{2 * k}", f"voltage{2 * k + 1}", 0.006,
                                 470e3, DarkCurrent(), 20e-9, 1e-6, GEOMETRY, GpioLine(path)))
    adc = IioAdc("ads7950", iio_root=f"{tmp}/sys", dev_dir=f"{tmp}/dev", trigger=TRIGGER)
    late_ms: list[float] = []

    def sleep(seconds: float) -> None:
        until = time.monotonic_ns() + seconds * 1e9
        time.sleep(seconds)
        late_ms.append((time.monotonic_ns() - until) / 1e6)

    fake.start()
    try:
        spinner.start(busy)
        session = PsdStreamSession(adc, sensors, 50.0, 0.0003, 1000.0, sleep=sleep,
                                   stop=threading.Event())
        session.open()
        readings = 0
        try:
            for _ in range(CYCLES):
                readings += len(session.poll())
        finally:
            session.close()
    finally:
        spinner.stop()
        fake.close()
        sys.setswitchinterval(previous)
    extra = [session.stats(s.name).extra for s in sensors]
    return {"late_ms": late_ms, "measured": readings / len(sensors),
            "skipped": sum(e["bad_windows"] for e in extra) / len(sensors),
            "restarts": extra[0]["overruns"]}


def sick_stamp_errors_ms(tmp: str, busy: bool, n: int = SICK_SCANS) -> list[float]:
    """Stamp minus first ray [ms] of ``n`` streamed scans through the driver."""
    spinner = BusyThread()
    from drivers.sick.session import SickSession, SickSettings
    from drivers.transport.serial import SerialPort, SerialSettings
    from sims.faults import FaultPlan
    from sims.pty_line import PtyLine
    from sims.sick_twin import LMS200, SickTwin

    world = World([[-5.0, 2.0, 5.0, 2.0]])
    line = PtyLine(f"{tmp}/lidar")
    twin = SickTwin("lidar", line, LMS200, world, Pose2D(0.0, 0.0, math.pi / 2),
                    faults=FaultPlan(garbage_on_plug=False))
    twin.boot_s = 0.0

    twin.start()
    session = SickSession(SerialPort(line.link_path, SerialSettings(9600, 8, "N", 1)),
                          SickSettings(boot_timeout_s=3.0), "lidar")
    errors: list[float] = []
    try:
        session.open()
        spinner.start(busy)
        readings = []
        while len(readings) < n:
            readings += [m.value for m in session.poll()]
        sent = list(twin.sent_scans)
        for reading in readings[1:]:
            i = twin.sent_index(reading.ranges, sent)
            if i is not None:
                errors.append((reading.stamp_mono_ns - sent[i].first_ray_ns) / 1e6)
    finally:
        spinner.stop()
        session.close()
        twin.close()
    return errors


def sonar_stamp_errors_ms(tmp: str, busy: bool, n: int = SONAR_READINGS) -> list[float]:
    """Stamp minus the twin's burst [ms] of ``n`` MaxBotix LV readings."""
    spinner = BusyThread()
    from drivers.sonar.maxbotix import MODELS
    from drivers.sonar.maxbotix_session import SETTINGS, MaxbotixSession
    from drivers.transport.serial import SerialPort
    from sims.faults import FaultPlan
    from sims.maxbotix_twin import MaxbotixTwin
    from sims.pty_line import PtyLine
    from sims.sonar_physics import Beam

    line = PtyLine(f"{tmp}/sonar")
    twin = MaxbotixTwin("sonar", line, MODELS["LV"], World([[2.0, -5.0, 2.0, 5.0]]),
                        Beam(Pose2D(), math.radians(10.0), 6.0),
                        faults=FaultPlan(garbage_on_plug=False))

    twin.start()
    session = MaxbotixSession(SerialPort(line.link_path, SETTINGS), MODELS["LV"], "sonar",
                              lambda: 20.0)
    errors: list[float] = []
    try:
        session.open()
        spinner.start(busy)
        readings = []
        while len(readings) < n:
            readings += [m.value for m in session.poll()]
        bursts = [b for b, _ in twin.bursts]
        for reading in readings[2:]:
            earlier = [b for b in bursts if b <= reading.stamp_mono_ns + 1_000_000]
            if earlier:
                errors.append((reading.stamp_mono_ns - max(earlier)) / 1e6)
    finally:
        spinner.stop()
        session.close()
        twin.close()
    return errors


def main() -> None:
    print(f"PSD session, two pulsed heads at 50 Hz, {CYCLES} cycles in one process "
          "(wake-up lateness at the slot boundaries)")
    print(f"  {'':<44} {'p50':>7} {'p99':>7} {'max':>7}  measured  skipped  restarts")
    for label, busy, switch_s in (
            ("alone (baseline)", False, SWITCH_INTERVAL_S),
            (f"busy thread beside, {SWITCH_INTERVAL_S * 1e3:g} ms hand-off (daemon)", True,
             SWITCH_INTERVAL_S),
            ("busy thread beside, 5 ms hand-off (Python's)", True, 0.005)):
        with tempfile.TemporaryDirectory(prefix="percept-timing-") as tmp:
            r = psd_cycles(tmp, busy, switch_s)
        late = r["late_ms"]
        share = r["measured"] / (CYCLES - 1)
        print(f"  {label:<44} {percentile(late, 50):>6.2f}  {percentile(late, 99):>6.2f}  "
              f"{max(late):>6.2f}  {r['measured']:>5.0f} ({100 * share:3.0f} %)  "
              f"{r['skipped']:>6.0f}  {r['restarts']:>7}")
    print("  target: beside a busy thread with the daemon's hand-off, >= 95 % measured")
    print(f"\nSICK LMS200 twin, 180 deg / 0.5 deg at 500 kBd over a pty, {SICK_SCANS} scans: "
          "stamp after the first ray [ms]")
    print(f"  {'':<44} {'p50':>7} {'p99':>7} {'max':>7}")
    for label, busy in (("alone", False), ("busy thread beside", True)):
        with tempfile.TemporaryDirectory(prefix="percept-timing-") as tmp:
            errors = sick_stamp_errors_ms(tmp, busy)
        print(f"  {label:<44} {percentile(errors, 50):>6.2f}  {percentile(errors, 99):>6.2f}  "
              f"{max(errors):>6.2f}")
    print("  target: p50 < 2 ms")
    print(f"\nMaxBotix LV twin over a pty, {SONAR_READINGS} readings: stamp after the burst [ms]")
    print(f"  {'':<44} {'p50':>7} {'p99':>7} {'max':>7}")
    for label, busy in (("alone", False), ("busy thread beside", True)):
        with tempfile.TemporaryDirectory(prefix="percept-timing-") as tmp:
            errors = sonar_stamp_errors_ms(tmp, busy)
        print(f"  {label:<44} {percentile(errors, 50):>6.2f}  {percentile(errors, 99):>6.2f}  "
              f"{max(errors):>6.2f}")
    print("  target: p50 < 3 ms")


if __name__ == "__main__":
    main()
