"""Sharp GP2Y0A session: integrated PSD rangers read as one voltage each.

The converter samples each sensor's output ``sample_rate_sps`` times a second, faster than
the sensor updates (every 38.3 +- 9.6 ms), and :class:`~drivers.psd.sharp.UpdateDetector`
turns the samples into one reading per sensor update, so a held value is never published
twice as if it were new. With a streaming backend (IIO buffer) and one sensor the kernel
paces and stamps the samples; otherwise the session reads on its own schedule.

Volts are corrected per unit as ``(v - offset_v) * gain`` before the curve (a per-unit table
replaces the datasheet curve). A saturated sample is no output of the sensor (a short, a
wrong full scale): a run of three clipped samples publishes an INVALID reading, at most once
per update period while it lasts, and is counted (a single clipped sample is a transition
glitch and is dropped). Published stamps never go backwards.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from drivers.adc.base import WATERMARK_S, AdcBackend, AdcSample
from drivers.errors import UnsupportedSetting
from drivers.psd.sharp import FoldbackLatch, SharpCurve, SharpModel, UpdateDetector
from drivers.reading import RangeStatus
from drivers.session import ChannelStats, Measurement

SATURATED_RUN = 3   # consecutive clipped samples that make a saturated output


@dataclass(frozen=True)
class IrSensor:
    name: str
    channel: str
    model: SharpModel
    curve: SharpCurve
    offset_v: float = 0.0
    gain: float = 1.0
    threshold_v: float = 0.004
    release_factor: float = 1.5


@dataclass(frozen=True)
class IrReading:
    """One sensor update: REP 117 range [m], its status, the corrected output [V]."""

    range_m: float
    status: RangeStatus
    volts: float
    inferred: bool          # the update was placed on the sensor's clock, not seen
    stamp_mono_ns: int      # middle of the measuring cycle that produced it
    receive_mono_ns: int


@dataclass
class _Track:
    sensor: IrSensor
    detector: UpdateDetector
    latch: FoldbackLatch
    stats: ChannelStats = field(default_factory=lambda: ChannelStats(
        extra={"saturated": 0, "glitches": 0, "updates_seen": 0, "updates_inferred": 0,
               "early_changes": 0}))
    last_invalid_ns: int = 0
    saturated_run: int = 0        # consecutive saturated samples
    last_stamp_ns: int = 0        # stamps published never go backwards


class IrRangerSession:
    """All Sharp rangers on one converter."""

    def __init__(self, adc: AdcBackend, sensors: Sequence[IrSensor], sample_rate_sps: float,
                 stream: bool = False, stop: threading.Event | None = None) -> None:
        self.adc = adc
        self.channels = tuple(s.name for s in sensors)
        self.sample_ns = int(1e9 / sample_rate_sps)
        self.sample_rate_sps = sample_rate_sps
        self.stream = stream and len(sensors) == 1 and hasattr(adc, "start_stream")
        self.stop = stop or threading.Event()
        self.tracks = {s.channel: _Track(
            s, UpdateDetector(s.model.update_period_s, s.model.update_tolerance_s,
                              s.threshold_v),
            FoldbackLatch(s.model, s.curve, s.release_factor)) for s in sensors}
        self._by_name = {t.sensor.name: t for t in self.tracks.values()}
        self._next_ns = 0

    def open(self) -> None:
        try:
            self.adc.open()
        except ValueError as exc:     # a setting the device does not have
            raise UnsupportedSetting(str(exc)) from exc
        for track in self.tracks.values():
            track.detector.reset()
            track.saturated_run = 0
        try:
            for channel in self.tracks:
                self.adc.scale(channel)     # the device has the channel
            if self.stream:
                # poll-driven: woken for 20 ms of scans at a time (each keeps its stamp)
                self.adc.start_stream(tuple(self.tracks), self.sample_rate_sps,
                                      watermark_s=WATERMARK_S)
        except ValueError as exc:
            self.adc.close()
            raise UnsupportedSetting(str(exc)) from exc
        except Exception:
            self.adc.close()
            raise
        self._next_ns = time.monotonic_ns()

    def close(self) -> None:
        self.adc.close()

    def stats(self, channel: str) -> ChannelStats:
        track = self._by_name[channel]
        d = track.detector
        track.stats.extra.update(glitches=d.glitches, updates_seen=d.detected,
                                 updates_inferred=d.inferred, early_changes=d.early)
        return track.stats

    def poll(self) -> list[Measurement]:
        if self.stream:
            samples = self.adc.read_stream(0.1)
        else:
            wait_ns = self._next_ns - time.monotonic_ns()
            if wait_ns > 0 and self.stop.wait(wait_ns / 1e9):
                return []
            samples = [self.adc.read(channel) for channel in self.tracks]
            self._next_ns += self.sample_ns
            if time.monotonic_ns() - self._next_ns > 10 * self.sample_ns:
                self._next_ns = time.monotonic_ns()   # far behind: restart the schedule
        out: list[Measurement] = []
        for sample in samples:
            track = self.tracks.get(sample.channel)
            if track is not None:
                out.extend(self._feed(track, sample))
        return out

    def _stamp(self, track: _Track, change_ns: int) -> int:
        """The published stamp: middle of the measuring cycle, never before the last one."""
        stamp = max(change_ns - track.detector.period_ns // 2, track.last_stamp_ns + 1)
        track.last_stamp_ns = stamp
        return stamp

    def _feed(self, track: _Track, sample: AdcSample) -> list[Measurement]:
        sensor = track.sensor
        receive = time.monotonic_ns()
        volts = (sample.volts - sensor.offset_v) * sensor.gain
        if sample.saturated:
            # one clipped sample is a transition glitch; a run of them is no sensor output
            track.stats.extra["saturated"] += 1
            track.saturated_run += 1
            if track.saturated_run < SATURATED_RUN:
                return []
            track.detector.reset()
            if sample.stamp_mono_ns - track.last_invalid_ns < track.detector.nominal_ns:
                return []
            track.last_invalid_ns = sample.stamp_mono_ns
            track.stats.bad_frames += 1
            return [Measurement(sensor.name, IrReading(
                math.nan, RangeStatus.INVALID, volts, False,
                self._stamp(track, sample.stamp_mono_ns), receive))]
        track.saturated_run = 0
        out = []
        for update in track.detector.feed(volts, sample.stamp_mono_ns):
            interpreted = track.latch.interpret(update.volts)
            track.stats.frames += 1
            out.append(Measurement(sensor.name, IrReading(
                interpreted.range_m, interpreted.status, update.volts, update.inferred,
                self._stamp(track, update.change_mono_ns), receive)))
        return out
