"""SICK LMS2xx / PLS twin: a laser scanner behind a pseudo-terminal.

Run it against its driver::

    twin = SickTwin("lidar", PtyLine("/tmp/lidar"), LMS200, world, mount); twin.start()

As the device: silent for ``boot_s`` after power-on, then the 0x90 power-on telegram at
9600 baud; every request answered by one ACK byte (NAK for a bad CRC) and the reply from
address 0x80; a baud change answered at the old rate, then the line switches; bytes that
arrive while the driver's line speed differs from ours are lost (a UART sees framing errors)
and what we send then reaches the driver as garbage. Installation mode needs the model's
password; variant (LMS only) and unit changes alter the values per scan; continuous output
sends the latest complete scan whenever the line is free, so at 9600 baud only a few per
cent of the mirror's scans get out. Ranges: ray casting in the shared world, Gaussian noise
(LMS 5 mm, PLS 17 mm: +-15 mm / +-5 cm at 3 sigma), the model's range limit; reflective
segments dazzle. Faults: garbage, bad CRC, NAK, dropped reply (FaultPlan), stall
(``silence``), unplug/replug, and :meth:`power_cycle`.

Each value is measured at its own instant of the mirror's sweep, from the robot's pose and
among the movers in the room then: value k at ``first ray + k * time_increment + (k mod R) / 75
s`` (:func:`drivers.sick.protocol.ray_times_s`: the mirror sweeps the field once a revolution
at 1 degree steps, ``time_increment`` = (resolution / 360 deg) / 75 s; an interlaced 0.5 / 0.25
degree scan takes R = 2 / 4 revolutions, revolution r measuring the values k with k mod R == r,
its start angle shifted by r resolution steps; which revolution measures which shift is our
decision, see there). On a robot turning at 0.3 rad/s a 180 deg / 0.5 deg scan turns 6 mrad
between its first and last measured values (20 ms), a 100 deg / 0.25 deg scan 13 mrad (44 ms: 3
ray spacings).

Cost: the values are cast in sub-sweeps, runs of one revolution's values within ``sub_sweep_s``
(1 ms) of mirror time (7 a revolution at 180 deg, 4 at 100 deg: 7 to 16 a scan), each from the
pose and among the movers at its mid-instant, all in one vectorised
:meth:`~sims.world.World.raycast_sweep`. No value is more than 0.5 ms from its sub-sweep's
instant: its yaw is off by at most 0.5 ms x the yaw rate (0.15 mrad at the built-in loop's 0.3
rad/s: 1/29 of the 0.25 deg ray spacing, 1/116 of 1 deg), its position by at most 0.5 ms x the
speed (75 um at 0.15 m/s; a mount 0.1 m off the turning centre adds 15 um at 0.3 rad/s), a
mover at 1 m/s by 0.5 mm: far below a ray spacing and the 5 mm noise. (A world turning faster
than ~1 rad/s wants a shorter ``sub_sweep_s``.) A streamed scan is cast ``scan_lead_s`` before
its last ray and sent on the mirror's schedule, so the time the casting takes does not make it
late.

Mounting: ``mount.yaw`` is the scanner's forward direction, its 90 degree ray; scanner angle
theta points at ``mount.yaw + theta - 90 deg``.
"""

from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass

import numpy as np

from drivers.sick import protocol as p
from drivers.sick.codec import ACK, NAK, Framer, Role, Telegram, encode
from sims.faults import FaultPlan
from sims.pty_line import PtyLine
from sims.serial_twin import SerialTwin, SimClock
from sims.world import Pose2D, World


@dataclass(frozen=True)
class SickModel:
    """What differs between the LMS200 and the PLS; the protocol code is shared."""

    name: str
    type_string: str
    password: bytes
    unit_m: float                 # factory unit
    variants: tuple[tuple[int, int], ...]
    max_range_m: float            # optical range limit
    noise_m: float                # 1 sigma
    bits_per_byte: int            # 10 for 8N1, 11 for 8E1
    bauds: tuple[int, ...]
    baud_needs_installation: bool
    has_variant_command: bool


LMS200 = SickModel("LMS200", "LMS200;30106;V02.10", p.PASSWORD_LMS, 0.001,
                   tuple(p.VARIANTS), 80.0, 0.005, 10, p.BAUD_RATES, False, True)
PLS101 = SickModel("PLS101", "PLS101-312;V03.01", p.PASSWORD_PLS, 0.01, ((180, 50),), 50.0,
                   0.0167, 11, (9600, 19200, 38400), True, False)


# How late the twin's thread may be for a scan and still keep the scanner's schedule [s]: a
# late wake-up of the twin (the host's scheduling) loses no scan; a longer stall does
CATCH_UP_S = 0.1


@dataclass
class SentScan:
    """A streamed scan as the twin sent it: for tests that find which one a reading is."""

    first_ray_ns: int           # mono ns of its first ray (the instant a stamp should give)
    due_ns: int                 # its last ray, when its telegram was due to start
    values: np.ndarray          # the raw B0 values
    unit_m: float
    telegram_bytes: int
    final_ns: int | None = None     # when its final byte was written (None: not (yet) sent)


class SickTwin(SerialTwin):
    """One scanner."""

    boot_s = 1.0            # power-on to the 0x90 telegram (a real LMS: up to about 60 s)
    mode_latency_s = 0.02   # mode changes (real: up to 3 s)
    config_write_s = 0.2    # 0x77 EEPROM write (real: up to 7 s)
    sub_sweep_s = 1e-3      # longest run of mirror time one pose and scene stand for
    scan_lead_s = 2e-3      # a streamed scan is cast this early, so it leaves on time

    def __init__(self, name: str, line: PtyLine, model: SickModel, world: World, mount: Pose2D,
                 clock: SimClock | None = None, faults: FaultPlan | None = None,
                 seed: int = 0, address: int = 0) -> None:
        super().__init__(name, line, 9600, model.bits_per_byte, faults)
        self.model = model
        self.world = world
        self.mount = mount
        self.clock = clock or SimClock()
        self.rng = random.Random(seed)
        self.np_rng = np.random.default_rng(seed)
        self.address = address
        self.framer = Framer(Role.DEVICE)
        self.config = p.QM_EXAMPLE_CONFIG.with_unit(model.unit_m)
        self.config = p.ConfigBlock(self.config.raw + bytes(2))   # 34-byte block
        self.variant = (180, 50)
        self.scans_sent = 0
        self.scans_skipped = 0
        self.lost_input_bytes = 0
        self.requests: list[int] = []   # commands received, for tests
        self.first_rays: list[int] = []  # mono ns of the first ray of each scan sent
        self.sent_scans: list[SentScan] = []   # the last 256 streamed, oldest first
        self._sub_sweeps: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._power_cycle_requested = False
        self._mute_next_reply = False
        self._power_on()

    # --- state -------------------------------------------------------------------------
    def _power_on(self) -> None:
        self.set_line(9600)
        self.framer.reset()
        self.mode = p.ON_REQUEST
        self.installation = False
        self._booted = False
        self._boot_at: float | None = None   # set when the boot starts: boot_s may change
        self._next_scan = 0.0

    def power_cycle(self) -> None:
        """Power off and on: back to 9600, deaf and silent while booting, then the power-on
        telegram. (Unit and variant persist: they live in EEPROM.) Thread safe: the twin's
        own thread carries it out."""
        self._power_cycle_requested = True

    def on_plugged(self) -> None:
        super().on_plugged()
        self._power_on()   # a replugged cable usually means a power cycle too

    @property
    def values_per_scan(self) -> int:
        return p.VARIANTS[self.variant]

    @property
    def unit_m(self) -> float:
        return self.config.unit_m

    # --- replies -------------------------------------------------------------------------
    def _reply(self, command: int, data: bytes = b"", status: int = 0x10) -> int | None:
        """Send the reply telegram; its final byte's mono ns (None: not sent)."""
        if self._mute_next_reply:   # drop_reply: the command took effect, its reply is lost
            self._mute_next_reply = False
            return None
        wire = bytearray(encode(Telegram(0x80 | self.address, command, data, status)))
        if self.faults.take("bad_crc"):
            wire[-1] ^= 0xA5
        return self.send(self.faults.apply(bytes(wire), b""))

    def sent_index(self, ranges: np.ndarray, sent: list[SentScan] | None = None) -> int | None:
        """Index in ``sent`` (default: :attr:`sent_scans` now; pass one copy for several
        readings, as the list moves on) of the streamed scan a driver's reading with
        ``ranges`` [m] came from (each scan's noise is its own, so its values name it), None
        if none did: for tests, which cannot tell by a stamp (it says when the driver read
        it, so how busy the machine was)."""
        ranges = np.asarray(ranges, dtype=np.float32)
        plain = np.isfinite(ranges)
        if not plain.any():
            return None
        scans = self.sent_scans if sent is None else sent
        found = [i for i, scan in enumerate(scans) if len(scan.values) == len(ranges)
                 and np.array_equal(ranges[plain], scan.values[plain].astype(np.float32)
                                    * np.float32(scan.unit_m))]
        return found[0] if len(found) == 1 else None

    def _status_reply(self) -> p.StatusReply:
        angle, resolution = self.variant
        return p.StatusReply("V02.10", self.mode, 0, self.config.measuring_mode, angle,
                             resolution, self.baudrate, False, self.address, self.unit_m,
                             (0,) * 8)

    def first_ray_s(self, complete_s: float) -> float:
        """CLOCK_MONOTONIC instant [s] of the first ray of the scan completed at
        ``complete_s`` [s]: (interlace - 1) mirror turns and the sweep before (what the driver
        stamps). The mirror is then at the field's far end; in an interlaced scan the first
        revolution measured the value there, so the last revolution's last value was one
        ``time_increment`` (18.5 / 9.3 us) earlier."""
        angle, resolution = self.variant
        return complete_s - (p.interlace(resolution) - 1) / p.MIRROR_HZ \
            - (angle / 360.0) / p.MIRROR_HZ

    def sub_sweeps(self) -> tuple[np.ndarray, np.ndarray]:
        """The current variant's sub-sweeps: (sub-sweep of each value, mid-instant of each
        sub-sweep [s after the first ray]). A sub-sweep is a run of one revolution's values
        within ``sub_sweep_s`` of mirror time (the sweep cut into equal pieces), so every
        value is within ``sub_sweep_s / 2`` of its sub-sweep's instant."""
        key = (*self.variant, self.sub_sweep_s)
        if key not in self._sub_sweeps:
            angle, resolution = self.variant
            offsets = p.ray_times_s(angle, resolution)
            revolution = np.arange(len(offsets)) % p.interlace(resolution)
            into_sweep = offsets - revolution / p.MIRROR_HZ   # k * time_increment
            sweep_s = (angle / 360.0) / p.MIRROR_HZ
            pieces = max(1, math.ceil(sweep_s / self.sub_sweep_s - 1e-9))
            piece = np.minimum((into_sweep / sweep_s * pieces).astype(np.intp), pieces - 1)
            _, group = np.unique(revolution * pieces + piece, return_inverse=True)
            first = np.full(group.max() + 1, np.inf)
            last = np.full(group.max() + 1, -np.inf)
            np.minimum.at(first, group, offsets)
            np.maximum.at(last, group, offsets)
            self._sub_sweeps[key] = (group, (first + last) / 2)
        return self._sub_sweeps[key]

    def scan_values(self, when_mono_ns: int | None = None) -> np.ndarray:
        """Raw B0 values of a scan of the world (device side of the codec) whose first ray
        was at ``when_mono_ns`` (CLOCK_MONOTONIC ns; default: the scan completed now): each
        value measured at its own instant of the sweep (``p.ray_times_s``), from the
        robot's pose and among the movers in the room then (per sub-sweep, see the module
        docstring)."""
        angle, resolution = self.variant
        n = self.values_per_scan
        start_deg = (180 - angle) / 2
        theta = np.radians(start_deg + np.arange(n) * resolution / 100.0)
        if when_mono_ns is None:
            when_mono_ns = int(self.first_ray_s(time.monotonic()) * 1e9)
        first = self.clock.world_time(when_mono_ns)
        group, instants = self.sub_sweeps()
        times = [first + float(dt) for dt in instants]
        path = self.world.path
        if path is None or path.is_stationary:
            origins = [self.world.sensor_pose(self.mount, first)] * len(times)
        else:
            origins = [self.world.sensor_pose(self.mount, t) for t in times]
        ranges, hit = self.world.raycast_sweep(origins, theta - math.pi / 2, group,
                                               self.model.max_range_m, t=times)
        noisy = ranges + self.np_rng.normal(0.0, self.model.noise_m, n)
        mode = p.MEASURING_MODES.get(self.config.measuring_mode, p.MEASURING_MODES[0])
        counts = np.round(np.maximum(noisy, 0.0) / self.unit_m)
        raw = np.where(counts >= p.FIRST_SPECIAL, p.ABOVE_MAX, counts)
        raw = np.where(np.isinf(ranges), p.NO_ECHO, raw)
        raw = np.where(self.world.is_reflective(hit), p.DAZZLED, raw)
        return (raw.astype(np.int64) & mode.distance_mask).astype(np.uint16)

    def _scan_data(self, first_ray_ns: int | None = None) -> bytes:
        """B0 data of the scan whose first ray was at ``first_ray_ns`` (default: the scan
        completed now, what a request gets)."""
        return self._scan_bytes(self.scan_values(first_ray_ns))

    def _scan_bytes(self, values: np.ndarray) -> bytes:
        data = p.encode_scan(values, self.unit_m)
        if self.config.real_time_indices:
            data += bytes((self.scans_sent & 0xFF, self.scans_sent & 0xFF))
        return data

    def _send_scan(self, data: bytes | None = None) -> int | None:
        final_ns = self._reply(p.SCAN, self._scan_data() if data is None else data)
        self.scans_sent += 1
        return final_ns

    # --- the device loop -----------------------------------------------------------------
    def serve(self) -> None:
        now = time.monotonic()
        if self._power_cycle_requested:
            self._power_cycle_requested = False
            self._power_on()
        if not self._booted:
            if self._boot_at is None:
                self._boot_at = now + self.boot_s
            while time.monotonic() < self._boot_at:   # booting: deaf, what arrives is lost
                self.lost_input_bytes += len(self.line.read(min(0.02, self._boot_at - now)))
                if self.stop_event.is_set() or self._power_cycle_requested:
                    return
                now = time.monotonic()
            self._booted = True
            self._reply(p.POWER_ON, self.model.type_string.ljust(21)[:21].encode("ascii"))
            return
        timeout = 0.02
        if self.mode == p.CONTINUOUS:
            timeout = max(0.0, min(timeout, self._next_scan - self.scan_lead_s - now))
        data = self.line.read(timeout)
        if data and self.silenced:
            self.lost_input_bytes += len(data)   # stalled: the firmware hears nothing either
            data = b""
        if data:
            if not self.client_baud_matches():
                self.lost_input_bytes += len(data)   # framing errors: nothing usable
            else:
                crc_errors = self.framer.stats.bad_crc
                for telegram in self.framer.feed(data):
                    self._handle(telegram)
                if self.framer.stats.bad_crc > crc_errors:
                    self.send(bytes((NAK,)))
        if self.mode == p.CONTINUOUS and time.monotonic() >= self._next_scan - self.scan_lead_s:
            self._stream_once()

    def _stream_once(self) -> None:
        """Send the scan completed at ``_next_scan`` (its last ray); the mirror keeps its
        own schedule, so the next complete scan after the line is free is sent next and
        those in between are lost (below 500 kBd, most of them). The scan is cast up to
        ``scan_lead_s`` before it completes (the world is a function of time) and sent when
        it does: the twin's own CPU time does not make it late.

        What is lost is decided on the scanner's timeline: the line is busy for the
        telegram's wire time from the moment the scan was due, however late the twin's thread
        got to send it (the host's scheduling is not the scanner's); only a twin behind by more
        than :data:`CATCH_UP_S` (a stalled host) skips to the present."""
        period = p.scan_period_s(self.variant[1])
        due = self._next_scan
        busy_s = 0.0
        if not self.silenced:
            first_ray_ns = int(self.first_ray_s(due) * 1e9)
            values = self.scan_values(first_ray_ns)
            data = self._scan_bytes(values)
            if self.wait_until(due):
                return
            self.first_rays = [*self.first_rays[-255:], first_ray_ns]
            # listed before its first byte leaves: a reader may have it before send returns
            sent = SentScan(first_ray_ns, int(due * 1e9), values, self.unit_m,
                            p.telegram_bytes(len(values), len(data) - 2 - 2 * len(values)))
            self.sent_scans = [*self.sent_scans[-255:], sent]
            sent.final_ns = self._send_scan(data)
            busy_s = sent.telegram_bytes * self.byte_time_s
        behind = time.monotonic() - due
        if behind <= busy_s + CATCH_UP_S:
            behind = busy_s
        skipped = max(0, math.floor(behind / period))
        self.scans_skipped += skipped
        self._next_scan = due + (skipped + 1) * period

    def _handle(self, telegram: Telegram) -> None:
        if telegram.address != self.address:
            return
        self.requests.append(telegram.command)
        if self.faults.take("nak"):
            self.send(bytes((NAK,)))
            return
        self.send(bytes((ACK,)))
        if self.faults.take("drop_reply"):
            self._mute_next_reply = True
        command, data = telegram.command, telegram.data
        reply = p.REPLY_OF.get(command)
        if command == p.MODE and data:
            self._mode(data[0], data[1:])
        elif command == p.REQUEST_SCAN:
            self._send_scan()
        elif command == p.STATUS:
            self._reply(reply, p.encode_status(self._status_reply()))
        elif command == p.ERRORS:
            self._reply(reply, b"")
        elif command == p.DEVICE_TYPE:
            self._reply(reply, self.model.type_string.encode("ascii"))
        elif command == p.VARIANT and self.model.has_variant_command and len(data) == 4:
            wanted = (int.from_bytes(data[:2], "little"), int.from_bytes(data[2:], "little"))
            ok = wanted in self.model.variants
            if ok:
                self.variant = wanted
            angle, resolution = self.variant
            self._reply(reply, bytes((int(ok),)) + angle.to_bytes(2, "little")
                        + resolution.to_bytes(2, "little"))
        elif command == p.READ_CONFIG:
            self._reply(reply, self.config.raw)
        elif command == p.WRITE_CONFIG and self.installation and len(data) in (32, 34):
            if self.wait_until(time.monotonic() + self.config_write_s):
                return
            self.config = p.ConfigBlock(bytes(data) + self.config.raw[len(data):])
            self._reply(reply, b"\x01" + self.config.raw[: len(data)])
        elif command == p.RESET:
            self._reply(p.RESET_ACK)
            self._power_on()
        else:
            self._reply(p.REFUSED, bytes((command,)))

    def _mode(self, code: int, extra: bytes) -> None:
        if self.wait_until(time.monotonic() + self.mode_latency_s):
            return
        if code == p.INSTALLATION:
            ok = extra == self.model.password
            self.installation = self.installation or ok
            self._reply(0xA0, b"\x00" if ok else b"\x01")
        elif code in p.BAUD_OF_MODE:
            baud = p.BAUD_OF_MODE[code]
            allowed = baud in self.model.bauds and (
                self.installation or not self.model.baud_needs_installation)
            self._reply(0xA0, b"\x00" if allowed else b"\x01")   # at the old rate
            if allowed:
                self.set_line(baud)
                self.framer.reset()
        elif code in (p.CONTINUOUS, p.ON_REQUEST):
            self.mode = code
            self.installation = False
            self._reply(0xA0, b"\x00")
            self._next_scan = time.monotonic() + p.scan_period_s(self.variant[1])
        else:
            self._reply(0xA0, b"\x01")

