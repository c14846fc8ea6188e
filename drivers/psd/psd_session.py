"""PSD session: 1-D PSDs read on two ADC channels each, optionally with a pulsed emitter.

One session owns one converter and every PSD wired to it, and measures them in turn at
``rate_hz``. A measurement of one PSD:

* **pulsed** (an emitter line is configured): read electrode 1 and 2 with the emitter off
  (it has been off since the end of the previous measurement, at least ``settle_s``), switch
  it on, wait ``settle_s``, read both again, switch it off. Signal = on - off per electrode,
  which cancels dark current and ambient light (synchronous detection); background = the off
  pair. Reading the off pair first, after the idle part of the cycle, saves a wake-up per
  measurement (a wake-up costs about 45 us of CPU on a virtual machine).
* **continuous**: read both electrodes and subtract the calibrated dark currents at the
  current temperature. Ambient light is not cancelled and biases the centroid toward the
  centre (the chapter's systematic error); the quality figure still reports it.

Electrode current = amplifier volts / ``transimpedance_ohm``. A saturated sample (the ADC or
its PGA clipped) makes the whole measurement SATURATED: no position, no range, counted. The
stamp is the middle of the emitter-on conversions.
"""

from __future__ import annotations

import contextlib
import enum
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from drivers.adc.base import AdcBackend, AdcSample, ChannelScale
from drivers.errors import DriverError, UnsupportedSetting
from drivers.gpio import GpioLine
from drivers.psd.position import EDGE_FRACTION, DarkCurrent, Triangulation, quality, spot_position
from drivers.reading import RangeStatus
from drivers.session import ChannelStats, Measurement

SHORT_WAIT_NS = 100_000_000   # waits up to this long sleep; longer ones wait on the stop event
MAX_BLOCK_S = 0.25            # poll returns (empty) rather than block longer: the supervisor's
                              # heartbeat, which the daemon's watchdog reads


class PsdStatus(enum.IntEnum):
    """Validity of one PSD measurement (values as published in ``PsdSpot.status``)."""

    OK = 0
    NO_SPOT = 1      # total current below min_signal: nothing lit, or too far
    SATURATED = 2    # an ADC sample clipped: the currents are bounds, not values
    OFF_DEVICE = 3   # the centroid is at the device's edge: the spot is partly off it


@dataclass(frozen=True)
class PsdSensor:
    """One PSD's wiring and calibration."""

    name: str
    channel1: str                      # ADC channel of electrode 1 (at -L/2)
    channel2: str                      # ADC channel of electrode 2 (at +L/2)
    length_m: float
    transimpedance_ohm: float
    dark: DarkCurrent
    min_signal_a: float
    good_signal_a: float
    geometry: Triangulation | None = None
    emitter: GpioLine | None = None
    temperature_c: Callable[[], float] = lambda: 25.0


class PsdReading(NamedTuple):
    """One measurement: currents [A], position [m], REP 117 range [m] (NaN: no geometry).
    A NamedTuple: immutable, and cheaper to make than a frozen dataclass."""

    status: PsdStatus
    position_m: float
    current1_a: float
    current2_a: float
    total_current_a: float
    background_a: float
    quality: float
    range_m: float
    range_status: RangeStatus | None
    pulsed: bool
    temperature_c: float
    stamp_mono_ns: int
    receive_mono_ns: int


def interpret(sensor: PsdSensor, signal1_a: float, signal2_a: float, background_a: float,
              saturated: bool, pulsed: bool, temperature_c: float, stamp_mono_ns: int,
              receive_mono_ns: int) -> PsdReading:
    """Signal currents -> a reading (pure; the session does the I/O)."""
    total = signal1_a + signal2_a
    q = 0.0 if saturated else quality(total, sensor.min_signal_a, sensor.good_signal_a)
    position = math.nan
    range_m, range_status = math.nan, None
    if saturated:
        status = PsdStatus.SATURATED
        range_status = RangeStatus.INVALID
    elif q == 0.0:
        status = PsdStatus.NO_SPOT
        range_status = RangeStatus.NO_RETURN
    else:
        position = spot_position(signal1_a, signal2_a, sensor.length_m)
        edge = EDGE_FRACTION * sensor.length_m / 2
        if abs(position) > edge:
            status = PsdStatus.OFF_DEVICE
            # near objects image toward electrode 2, far ones toward electrode 1
            range_status = RangeStatus.TOO_NEAR if position > 0 else RangeStatus.NO_RETURN
        else:
            status = PsdStatus.OK
            range_status = RangeStatus.GOOD
            if sensor.geometry is not None:
                range_m = sensor.geometry.distance(position)
    if sensor.geometry is None:
        range_m, range_status = math.nan, None
    elif range_status is not RangeStatus.GOOD:
        range_m = range_status.encode(math.nan)
    return PsdReading(status, position, signal1_a, signal2_a, total, background_a, q,
                      range_m, range_status, pulsed, temperature_c, stamp_mono_ns,
                      receive_mono_ns)


def known_scale(adc: AdcBackend, channel: str) -> ChannelScale:
    """``channel``'s scale; UnsupportedSetting when the converter lacks the channel or its
    code width is unknown (saturation could not be seen)."""
    try:
        scale = adc.scale(channel)
    except ValueError as exc:
        raise UnsupportedSetting(str(exc)) from exc
    if scale.raw_max >= 2 ** 62:
        raise UnsupportedSetting(f"{adc.description}: the code width of {channel} is unknown, "
                                 "so saturation could not be seen: no position from it")
    return scale


def count_reading(stats: ChannelStats, reading: PsdReading) -> None:
    """A reading in its sensor's counters: a saturated one is a bad frame, the others good
    (no spot and off the device counted apart)."""
    if reading.status is PsdStatus.SATURATED:
        stats.bad_frames += 1
        stats.extra["saturated"] += 1
    else:
        stats.frames += 1
        if reading.status is PsdStatus.NO_SPOT:
            stats.extra["no_spot"] += 1
        elif reading.status is PsdStatus.OFF_DEVICE:
            stats.extra["off_device"] += 1


class PsdSession:
    """Measures every PSD on one converter in turn, ``rate_hz`` times a second."""

    def __init__(self, adc: AdcBackend, sensors: Sequence[PsdSensor], rate_hz: float,
                 settle_s: float, stop: threading.Event | None = None,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.adc = adc
        self.sensors = list(sensors)
        self.channels = tuple(s.name for s in sensors)
        self.period_ns = int(1e9 / rate_hz)
        self.settle_s = settle_s
        self.stop = stop or threading.Event()
        self.sleep = sleep
        self._stats = {s.name: ChannelStats(extra={"saturated": 0, "no_spot": 0,
                                                   "off_device": 0, "overruns": 0})
                       for s in sensors}
        self._next_ns = 0
        self._off_since_ns: dict[str, int] = {}

    def open(self) -> None:
        try:
            self.adc.open()
        except ValueError as exc:     # a channel or setting the device does not have
            raise UnsupportedSetting(str(exc)) from exc
        try:
            for sensor in self.sensors:
                for channel in (sensor.channel1, sensor.channel2):
                    known_scale(self.adc, channel)
                if sensor.emitter is not None:
                    sensor.emitter.open()
                    sensor.emitter.set(False)
                    self._off_since_ns[sensor.name] = time.monotonic_ns()
        except Exception:
            self.close()
            raise
        self._next_ns = time.monotonic_ns() + int(self.settle_s * 1e9)

    def close(self) -> None:
        for sensor in self.sensors:
            if sensor.emitter is not None:
                with contextlib.suppress(DriverError):
                    sensor.emitter.set(False)
                sensor.emitter.close()
        self.adc.close()

    def stats(self, channel: str) -> ChannelStats:
        return self._stats[channel]

    def poll(self) -> list[Measurement]:
        wait_ns = self._next_ns - time.monotonic_ns()
        if wait_ns > 0:
            # a short wait is a plain sleep (no Condition and lock a call, as Event.wait
            # makes): a stop is then seen at most SHORT_WAIT_NS late
            if wait_ns > MAX_BLOCK_S * 1e9:
                self.stop.wait(MAX_BLOCK_S)
                return []                   # not due yet: the next call waits on
            if wait_ns > SHORT_WAIT_NS:
                self.stop.wait(wait_ns / 1e9)
            else:
                time.sleep(wait_ns / 1e9)
            if self.stop.is_set():
                return []
        out = [Measurement(s.name, self.measure(s)) for s in self.sensors]
        self._next_ns += self.period_ns
        now = time.monotonic_ns()
        if now - self._next_ns > self.period_ns:
            # fell more than a cycle behind (a slow bus): restart the schedule, count it
            for sensor in self.sensors:
                self._stats[sensor.name].extra["overruns"] += 1
            self._next_ns = now
        return out

    def _pair(self, sensor: PsdSensor) -> tuple[AdcSample, AdcSample]:
        return self.adc.read(sensor.channel1), self.adc.read(sensor.channel2)

    def measure(self, sensor: PsdSensor) -> PsdReading:
        r = sensor.transimpedance_ohm
        temperature = sensor.temperature_c()
        if sensor.emitter is not None:
            off_for_s = (time.monotonic_ns() - self._off_since_ns.get(sensor.name, 0)) / 1e9
            if off_for_s < self.settle_s:
                self.sleep(self.settle_s - off_for_s)
            read = self.adc.read
            off1, off2 = read(sensor.channel1), read(sensor.channel2)
            sensor.emitter.set(True)
            try:
                self.sleep(self.settle_s)
                on1, on2 = read(sensor.channel1), read(sensor.channel2)
            finally:
                # never leave a pulse-rated emitter on through a bus error and the back-off
                sensor.emitter.set(False)
                self._off_since_ns[sensor.name] = time.monotonic_ns()
            saturated = on1.saturated or on2.saturated or off1.saturated or off2.saturated
            signal1 = (on1.volts - off1.volts) / r
            signal2 = (on2.volts - off2.volts) / r
            background = (off1.volts + off2.volts) / r
        else:
            on1, on2 = self._pair(sensor)
            saturated = on1.saturated or on2.saturated
            dark1, dark2 = sensor.dark.at(temperature)
            signal1 = on1.volts / r - dark1
            signal2 = on2.volts / r - dark2
            background = dark1 + dark2
        reading = interpret(sensor, signal1, signal2, background, saturated,
                            sensor.emitter is not None, temperature,
                            (on1.stamp_mono_ns + on2.stamp_mono_ns) // 2, time.monotonic_ns())
        count_reading(self._stats[sensor.name], reading)
        return reading
