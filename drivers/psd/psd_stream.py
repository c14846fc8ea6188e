"""PSD session on a buffered IIO capture: every PSD on one converter from one triggered stream.

The converter scans all the PSDs' channels continuously (an IIO triggered buffer, e.g. the
ti-ads7950 driver paced by an hrtimer trigger at ``scan_rate_sps``), each scan stamped by the
kernel. The session only switches the emitters and sorts the scans by their stamps, so a
cycle of N pulsed heads costs N + 1 wake-ups and one read, none waiting for a conversion (the
one-shot :class:`~drivers.psd.psd_session.PsdSession` makes four reads a head, each waiting
for its conversion).

A cycle (``1 / rate_hz``) is slot 0 with every emitter off, then one slot of ``pulse_s`` per
pulsed head with its emitter on. Decision: one all-off slot for everyone, not each head
taking its background while another head's emitter is on: a head that sees a neighbour's
spot (crosstalk) would subtract that light from its own signal. With ``together`` (heads that
cannot see each other's spots, e.g. looking different ways) every emitter pulses in one
slot: two slots a cycle, however many heads. ``pulse_s`` bounds each emitter's duty cycle
(``pulse_s * rate_hz``, as a pulse-rated LED needs); 0 splits the cycle into equal slots.
The slots are windows of scan stamps::

    |<- slot 0: all off ---------->|<- slot 1: head A on ->|<- slot 2: head B on ->|<- 0 ..
     t1+settle+lag ............. t0  t1+settle+lag ...... t0  t1+settle+lag ...... t0

where t0 / t1 are the clock just before / after the emitter writes of a slot boundary,
``settle_s`` keeps out the scans converted while the emitter and the amplifiers settle, and
``STAMP_LAG_S`` the scans stamped after the switch but sampled before it (the kernel stamps
a scan when its SPI transfer has completed and the trigger's thread has run).

A head's measurement: the mean codes of its on-window minus the background, which is the
all-off windows before and after interpolated to the on-window's mean stamp (a linear drift
of ambient light cancels); it is computed when the following all-off window closes, about one
cycle after the pulse, and stamped at the on-window's mean scan stamp. A code at the
converter's limit anywhere in the windows used makes the measurement SATURATED. A window
that lasted under half its planned length (a late wake-up squeezed it) or holds under
``MIN_SCAN_SHARE`` of the scans its length should bring (none at all, or most lost: the
kernel buffer overflowed, the trigger stalled) is not used: the measurement is skipped and
counted (``bad_windows``), never made from what is left. A hole in a window's scans does not
bias it: the background is interpolated between the windows' mean scan stamps, whatever
scans they hold. A head without an emitter (continuous)
averages the all-off windows of its cycle (no other head's light) and subtracts its
calibrated dark current, as the one-shot session does.

Mains-lit rooms: lights flicker at 100 or 120 Hz; a slot of a few ms averages only part of a
flicker period, so the background differs between slots. Choose ``rate_hz`` and ``pulse_s``
so that the windows span whole flicker periods, or accept the residual (the quality figure
reports background).

Units: currents [A], volts [V], times CLOCK_MONOTONIC ns unless named ``_s``.
"""

from __future__ import annotations

import bisect
import contextlib
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

from drivers.adc.base import ChannelScale
from drivers.adc.iio import READ_SCANS
from drivers.errors import DeviceTimeout, DriverError, UnsupportedSetting
from drivers.psd.psd_session import (
    PsdReading,
    PsdSensor,
    count_reading,
    interpret,
    known_scale,
)
from drivers.session import ChannelStats, Measurement

STALL_S = 0.5          # no scan for this long: ask the driver whether the buffer still runs
TIMEOUT_S = 2.0        # no scan for this long while it runs: DeviceTimeout
STAMP_LAG_S = 0.0002   # a scan's kernel stamp may follow its sampling by this much
MIN_SCAN_SHARE = 0.25  # a window with fewer of the scans its length should bring is not used
MAX_BLOCK_S = 0.25     # poll returns (empty) rather than block longer: the supervisor's
                       # heartbeat, which the daemon's watchdog reads


class ScanStream(Protocol):
    """What the session needs of a buffered backend (:class:`drivers.adc.iio.IioAdc`)."""

    description: str

    def open(self) -> None: ...

    def close(self) -> None: ...

    def scale(self, channel: str) -> ChannelScale: ...

    def start_stream(self, channels: tuple[str, ...], rate_sps: float) -> None: ...

    def stream_stamped(self) -> bool: ...

    def read_scans(self, timeout_s: float) -> tuple[Sequence[int], list[Sequence[int]]]: ...

    def check_stream(self) -> None: ...

    def stop_stream(self) -> None: ...


class _Window:
    """Scans stamped in [start, end) while one slot's emitters were settled: per stream
    column the sum of codes and whether any clipped."""

    __slots__ = ("clipped", "cycle", "end_ns", "n", "planned_ns", "slot", "stamp_sum",
                 "start_ns", "sums", "volts")

    def __init__(self, cycle: int, slot: int, start_ns: int, planned_ns: int,
                 width: int) -> None:
        self.cycle = cycle
        self.slot = slot
        self.start_ns = start_ns
        self.end_ns = 1 << 62               # open until the next boundary
        self.planned_ns = planned_ns        # how long it should last
        self.sums = [0] * width
        self.clipped = [False] * width
        self.n = 0
        self.stamp_sum = 0
        self.volts: list[float] = []        # mean volts per column, once used

    def mean_volts(self, scales: Sequence[ChannelScale]) -> list[float]:
        """Mean volts per column (computed once; scans added later clear it); [] when no
        scan fell in the window."""
        if not self.volts and self.n:
            n = self.n
            self.volts = [(total / n + scale.offset) * scale.scale_v
                          for total, scale in zip(self.sums, scales, strict=True)]
        return self.volts

    def usable(self, period_ns: float) -> bool:
        """Closed, at least half as long as planned, and holding scans: at least
        ``MIN_SCAN_SHARE`` of those its length should bring, and one."""
        if self.n == 0 or self.end_ns >= 1 << 62:
            return False
        length = self.end_ns - self.start_ns
        return (length >= self.planned_ns // 2
                and self.n >= MIN_SCAN_SHARE * length / period_ns)


class PsdStreamSession:
    """Measures every PSD on one streaming converter, ``rate_hz`` times a second.

    ``clock`` (CLOCK_MONOTONIC ns) and ``sleep`` are the session's time and its waits at the
    slot boundaries (``stop.wait`` its waits past ``MAX_BLOCK_S``): a test moves one clock
    for them and the converter's twin, and makes a wake-up late on purpose."""

    def __init__(self, adc: ScanStream, sensors: Sequence[PsdSensor], rate_hz: float,
                 settle_s: float, scan_rate_sps: float, together: bool = False,
                 pulse_s: float = 0.0, stop: threading.Event | None = None,
                 sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.adc = adc
        self.sensors = list(sensors)
        self.channels = tuple(s.name for s in sensors)
        self.pulsed = [s for s in self.sensors if s.emitter is not None]
        # the heads lit in each slot: slot 0 none; then one head a slot, or all in slot 1
        self._lit: list[list[PsdSensor]] = [[]]
        if self.pulsed:
            self._lit += [self.pulsed] if together else [[sensor] for sensor in self.pulsed]
        self._on_slot = {sensor.name: k for k, lit in enumerate(self._lit) for sensor in lit}
        self.slots = len(self._lit)
        cycle_ns = int(1e9 / rate_hz)
        pulse_ns = int(pulse_s * 1e9) if pulse_s > 0 else cycle_ns // self.slots
        if self.slots > 1 and (self.slots - 1) * pulse_ns >= cycle_ns:
            raise ValueError(f"{self.slots - 1} pulses of {pulse_s} s do not fit a cycle of "
                             f"{1 / rate_hz} s")
        self.slot_ns = [cycle_ns - (self.slots - 1) * pulse_ns] + [pulse_ns] * (self.slots - 1)
        self.guard_ns = int(settle_s * 1e9) + int(STAMP_LAG_S * 1e9)
        self.scan_rate_sps = scan_rate_sps
        self.period_ns = 1e9 / scan_rate_sps
        self.stop = stop or threading.Event()
        self.sleep = sleep
        self.clock = clock
        wired: list[str] = []
        for sensor in self.sensors:
            for channel in (sensor.channel1, sensor.channel2):
                if channel not in wired:
                    wired.append(channel)
        self.stream_channels = tuple(wired)
        self._columns = {s.name: (wired.index(s.channel1), wired.index(s.channel2))
                         for s in self.sensors}
        self._stats = {s.name: ChannelStats(extra={"saturated": 0, "no_spot": 0,
                                                   "off_device": 0, "overruns": 0,
                                                   "bad_windows": 0})
                       for s in self.sensors}
        self._scales: list[ChannelScale] = []
        self._tops: list[int] = []
        self._bottoms: list[int | None] = []
        self._windows: list[_Window] = []
        self._slot = 0
        self._cycle = 0
        self._next_ns = 0
        self._last_scan_ns = 0
        self._streaming = False

    def _window(self, cycle: int, slot: int, start_ns: int) -> _Window:
        return _Window(cycle, slot, start_ns, self.slot_ns[slot] - self.guard_ns,
                       len(self.stream_channels))

    # -- life cycle ------------------------------------------------------------------------

    def open(self) -> None:
        try:
            self.adc.open()
        except ValueError as exc:
            raise UnsupportedSetting(str(exc)) from exc
        try:
            self._scales = [known_scale(self.adc, channel)  # type: ignore[arg-type]
                            for channel in self.stream_channels]
            # the codes at which a channel clips (ChannelScale.saturated, per column)
            self._tops = [scale.raw_max for scale in self._scales]
            self._bottoms = [scale.raw_min if scale.raw_min < 0 else None
                             for scale in self._scales]
            for sensor in self.pulsed:
                assert sensor.emitter is not None
                sensor.emitter.open()
                sensor.emitter.set(False)
            try:
                self.adc.start_stream(self.stream_channels, self.scan_rate_sps)
            except ValueError as exc:
                raise UnsupportedSetting(str(exc)) from exc
            self._streaming = True
            if not self.adc.stream_stamped():
                raise UnsupportedSetting(
                    f"{self.adc.description}: the scans carry no timestamp on a known clock, "
                    "so they cannot be sorted into emitter-on and emitter-off windows")
        except Exception:
            self.close()
            raise
        now = self.clock()
        self._windows = [self._window(0, 0, now)]
        self._slot, self._cycle = 0, 0
        self._next_ns = now + self.slot_ns[0]
        self._last_scan_ns = now

    def close(self) -> None:
        for sensor in self.pulsed:
            assert sensor.emitter is not None
            with contextlib.suppress(DriverError):
                sensor.emitter.set(False)
            sensor.emitter.close()
        if self._streaming:
            self._streaming = False
            with contextlib.suppress(DriverError):
                self.adc.stop_stream()
        self.adc.close()

    def stats(self, channel: str) -> ChannelStats:
        return self._stats[channel]

    # -- the cycle -------------------------------------------------------------------------

    def poll(self) -> list[Measurement]:
        """Run the slot boundaries up to the end of the next all-off window (a cycle),
        switching the emitters at each; then read the buffer, sort the scans into their
        windows and return the measurements those windows complete. One read a cycle: the
        kernel buffer holds the cycle's scans meanwhile. [] when stopped, and after
        ``MAX_BLOCK_S`` of a longer wait (the next call goes on with the cycle)."""
        give_up_ns = self.clock() + int(MAX_BLOCK_S * 1e9)
        while True:
            now = self.clock()
            wait_ns = self._next_ns - now
            if wait_ns > 0:
                if self._next_ns > give_up_ns:
                    self.stop.wait(max(0, give_up_ns - now) / 1e9)
                    return []
                self.sleep(wait_ns / 1e9)
                if self.stop.is_set():
                    return []
            t1 = self._boundary()
            if self._slot == 1 or self.slots == 1:
                break           # an all-off window just closed: a cycle is complete
        self._take_scans(t1)
        return self._complete()

    def _boundary(self) -> int:
        """Close the current window, switch the emitters for the next slot and open its
        window; returns the clock after the switch [ns]."""
        slot = (self._slot + 1) % self.slots
        cycle = self._cycle + (slot == 0)
        t0 = self.clock()
        try:
            self._switch(slot)
        finally:
            t1 = self.clock()
            self._windows[-1].end_ns = t0
            self._windows.append(self._window(cycle, slot, t1 + self.guard_ns))
            self._slot, self._cycle = slot, cycle
        self._next_ns += self.slot_ns[slot]
        if self._next_ns <= t1 + self.guard_ns:
            # woke a slot or more late: the new window would end before it began; restart
            # the schedule from now (the squeezed windows are left unused), count it
            for sensor in self.sensors:
                self._stats[sensor.name].extra["overruns"] += 1
            self._next_ns = t1 + self.slot_ns[slot]
        return t1

    def _switch(self, slot: int) -> None:
        """Emitters for ``slot``: the previous slot's heads off first, then this one's on."""
        for sensor in self._lit[self._slot]:
            sensor.emitter.set(False)       # type: ignore[union-attr]
        for sensor in self._lit[slot]:
            sensor.emitter.set(True)        # type: ignore[union-attr]

    def _take_scans(self, now_ns: int) -> None:
        """Read what the buffer holds and add each scan to the window its stamp falls in."""
        got = 0
        while True:
            stamps, columns = self.adc.read_scans(0)
            if stamps:
                got += len(stamps)
                self._sort(stamps, columns)
            if len(stamps) < READ_SCANS:
                break
        if got:
            self._last_scan_ns = now_ns
            return
        quiet_s = (now_ns - self._last_scan_ns) / 1e9
        if quiet_s > STALL_S:
            self.adc.check_stream()                  # TransportError: switched off
            if quiet_s > TIMEOUT_S:
                raise DeviceTimeout(f"{self.adc.description}: no scan for {quiet_s:.1f} s "
                                    "(the trigger stopped?)")

    def _sort(self, stamps: Sequence[int], columns: list[Sequence[int]]) -> None:
        """Add the scans (stamps ascending, as the kernel pushes them) to the windows they
        fall in; scans in a settling gap, or older than every window kept, are dropped."""
        for window in self._windows:
            if window.end_ns <= stamps[0]:
                continue
            lo = bisect.bisect_left(stamps, window.start_ns)
            hi = bisect.bisect_left(stamps, window.end_ns, lo)
            if hi > lo:
                window.n += hi - lo
                window.stamp_sum += sum(stamps[lo:hi])
                window.volts = []
                sums, clipped = window.sums, window.clipped
                for i, (column, top, bottom) in enumerate(zip(columns, self._tops,
                                                              self._bottoms, strict=True)):
                    part = column[lo:hi]
                    sums[i] += sum(part)
                    if max(part) >= top or (bottom is not None and min(part) <= bottom):
                        clipped[i] = True
            if hi >= len(stamps):
                break

    def _complete(self) -> list[Measurement]:
        """The measurements the window that just closed completes: with no emitter, its own
        cycle; else, when it is an all-off window, the cycle before it."""
        windows = self._windows
        closed = windows[-2]
        if not self.pulsed:
            self._windows = windows[-1:]
            return self._measure_continuous([closed])
        if closed.slot != 0 or closed.cycle == 0:
            return []
        cycle = closed.cycle - 1
        mine = {w.slot: w for w in windows if w.cycle == cycle}
        out = []
        for sensor in self.pulsed:
            reading = self._measure_pulsed(sensor, mine.get(0),
                                           mine.get(self._on_slot[sensor.name]), closed)
            if reading is not None:
                out.append(Measurement(sensor.name, reading))
        if 0 in mine:
            out.extend(self._measure_continuous([mine[0]]))
        self._windows = [w for w in windows if w.cycle > cycle]
        return out

    # -- arithmetic ------------------------------------------------------------------------

    def _bad(self, sensor: PsdSensor) -> None:
        stats = self._stats[sensor.name]
        stats.extra["bad_windows"] += 1
        stats.bad_frames += 1

    def _measure_pulsed(self, sensor: PsdSensor, before: _Window | None, on: _Window | None,
                        after: _Window) -> PsdReading | None:
        """On-window minus the background of the all-off windows either side, interpolated
        to the pulse's mean stamp."""
        period = self.period_ns
        if (on is None or before is None or not on.usable(period)
                or not before.usable(period) or not after.usable(period)):
            self._bad(sensor)
            return None
        a, b = self._columns[sensor.name]
        lit = on.mean_volts(self._scales)
        first, last = before.mean_volts(self._scales), after.mean_volts(self._scales)
        stamp = on.stamp_sum // on.n
        t_first, t_last = before.stamp_sum // before.n, after.stamp_sum // after.n
        w = (stamp - t_first) / (t_last - t_first) if t_last != t_first else 0.5
        off1 = first[a] + w * (last[a] - first[a])
        off2 = first[b] + w * (last[b] - first[b])
        clipped = any(window.clipped[a] or window.clipped[b] for window in (on, before, after))
        r = sensor.transimpedance_ohm
        reading = interpret(sensor, (lit[a] - off1) / r, (lit[b] - off2) / r, (off1 + off2) / r,
                            clipped, True, sensor.temperature_c(), stamp, self.clock())
        count_reading(self._stats[sensor.name], reading)
        return reading

    def _measure_continuous(self, windows: Sequence[_Window]) -> list[Measurement]:
        """Heads without an emitter: the mean over ``windows``, minus the dark current."""
        out = []
        windows = [w for w in windows if w.usable(self.period_ns)]
        n = sum(w.n for w in windows)
        for sensor in self.sensors:
            if sensor.emitter is not None:
                continue
            if n == 0:
                self._bad(sensor)
                continue
            a, b = self._columns[sensor.name]
            scale_a, scale_b = self._scales[a], self._scales[b]
            v1 = (sum(w.sums[a] for w in windows) / n + scale_a.offset) * scale_a.scale_v
            v2 = (sum(w.sums[b] for w in windows) / n + scale_b.offset) * scale_b.scale_v
            stamp = sum(w.stamp_sum for w in windows) // n
            clipped = any(w.clipped[a] or w.clipped[b] for w in windows)
            temperature = sensor.temperature_c()
            dark1, dark2 = sensor.dark.at(temperature)
            r = sensor.transimpedance_ohm
            reading = interpret(sensor, v1 / r - dark1, v2 / r - dark2, dark1 + dark2, clipped,
                                False, temperature, stamp, self.clock())
            count_reading(self._stats[sensor.name], reading)
            out.append(Measurement(sensor.name, reading))
        return out
