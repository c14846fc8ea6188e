"""What one chip family's kernel driver makes of its chip: the interface of an IIO template.

The tree (:class:`sims.iio.tree.FakeIioDevice`) plays the IIO core and sysfs: directories,
attribute files, the ``_raw`` FIFOs, the buffer's enable, scan elements and kfifo, triggers,
``/dev/iio:deviceN``. A template (:mod:`sims.iio.ads1015`, :mod:`sims.iio.mcp3008`,
:mod:`sims.iio.ads7950`) plays the chip and its driver: the channel specs, the attribute files
the driver adds (scales, rates), the scan types, the conversion of input volts to codes, and
the driver's own decisions: whether a one-shot read claims direct mode and waits for a
conversion, how many channels a buffer takes, what paces it, and how its scans come.

A template's methods run with the tree's lock held unless they say otherwise; times are
CLOCK_MONOTONIC nanoseconds.
"""

from __future__ import annotations

import random
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from drivers.adc.iio_scan import ScanEncoder, ScanType
from sims.analog import AnalogInputs


@dataclass(frozen=True)
class Channel:
    """One IIO channel of a chip: ``in_<name>_raw`` converts ``positive`` against
    ``negative`` (None: against ground)."""

    name: str                   # IIO name: "voltage0-voltage1"
    positive: int
    negative: int | None
    scan_index: int | None      # None: not a scan element


@dataclass
class Capture:
    """A running buffer: which channels, the scan format, the schedule, the kfifo size."""

    channels: tuple[Channel, ...]   # every enabled channel, in scan order
    encoder: ScanEncoder        # the kernel's scan of the channels [+ the timestamp]
    timestamp: bool             # the timestamp element is enabled
    clock_id: int               # the clock of the stamps (current_timestamp_clock)
    rate_sps: float
    start_ns: int               # scan k is due at start_ns + k / rate_sps
    capacity_scans: int         # the kfifo: roundup_pow_of_two(buffer0/length)
    k: int = 1
    next_ns: int = 0            # when the next scan is due
    watermark: int = 1          # buffer0/watermark: a poll()ing reader wakes at this many scans
    held: list[bytes] = field(default_factory=list)   # converted, not yet queued

    def due_ns(self, k: int) -> int:
        """When scan ``k`` of the absolute schedule is due [monotonic ns]."""
        return self.start_ns + round(k * 1e9 / self.rate_sps)

    @property
    def channel(self) -> Channel:
        """The first enabled channel (ti-ads1015: the only one)."""
        return self.channels[0]

    def pack(self, codes: list[int] | tuple[int, ...], stamp_ns: int) -> bytes:
        """One scan of ``codes`` (one per channel), stamped ``stamp_ns`` on the capture's clock
        when the timestamp is enabled."""
        if self.timestamp:
            return self.encoder.pack(*codes, stamp_ns)
        return self.encoder.pack(*codes)


class IioTemplate:
    """The base of a chip family's template: a chip without a buffer whose one-shot read
    converts at once (override what the family's driver does differently).

    ``pins`` are the chip's inputs; ``noise_lsb`` adds Gaussian conversion noise (RMS, in
    codes; ``seed`` seeds it).
    """

    driver = ""                     # the kernel driver ("ti-ads1015")
    channels: tuple[Channel, ...] = ()
    buffered = False                # has buffer0/, scan elements and a trigger
    timestamp_index: int | None = None   # the soft timestamp's scan index
    onehot = False                  # iio_validate_scan_mask_onehot: one channel per scan
    trigger_paced = False           # scans at the trigger's rate (else at the data rate)
    direct_mode = False             # a one-shot read claims direct mode (EBUSY while a
                                    # capture runs) and may wait for its conversion
    converts_when_due = False       # due_scans converts each scan at its own due instant
                                    # however late it is called (an absolute schedule), so
                                    # the twin may wake once per watermark, not per scan

    def __init__(self, name: str, pins: AnalogInputs, noise_lsb: float = 0.0,
                 seed: int = 0) -> None:
        self.name = name            # the device's ``name`` attribute
        self.pins = pins
        self.noise_lsb = noise_lsb
        self.mutex = threading.Lock()   # the driver's lock around a direct-mode read
        self._rng = random.Random(seed)

    # -- what the driver registers ----------------------------------------------------------

    def power_on(self, now_ns: int) -> None:
        """Probe-time state of the chip and driver."""

    def files(self) -> dict[str, str]:
        """The attribute files the driver adds at probe: relative path -> content."""
        return {}

    def writable(self) -> list[tuple[str, Callable[[str], str | None]]]:
        """The driver's writable settings: (relative path, apply), ``apply(text)`` giving the
        text to show or None when the kernel would refuse the write."""
        return []

    def scan_type(self, channel: Channel) -> ScanType:
        raise NotImplementedError(f"{self.name} has no buffer")

    def fill(self, channel: Channel) -> int:
        """Bits of the channel's scan words outside its value (ti-ads7950: the address)."""
        return 0

    # -- the conversion ---------------------------------------------------------------------

    def lsb_v(self, channel: Channel) -> float:
        """Volts per code of ``channel`` as the chip converts it."""
        raise NotImplementedError

    def code_range(self) -> tuple[int, int]:
        """The lowest and highest code (a conversion clips to them)."""
        raise NotImplementedError

    def convert(self, channel: Channel, mono_ns: int) -> int:
        """The code a conversion of ``channel`` ending at ``mono_ns`` gives."""
        volts = self.pins.differential(channel.positive, channel.negative, mono_ns)
        low, high = self.code_range()
        codes = volts / self.lsb_v(channel)
        if self.noise_lsb:
            codes += self._rng.gauss(0.0, self.noise_lsb)
        return int(max(low, min(high, round(max(-1e9, min(1e9, codes))))))

    # -- one-shot reads in direct mode ------------------------------------------------------

    def begin_read(self, channel: Channel, now_ns: int) -> int:
        """A direct-mode read of ``channel`` starts (the tree holds :attr:`mutex`): how long
        the driver waits before it takes the conversion [ns]."""
        return 0

    def end_read(self) -> None:
        """The read's conversion is taken."""

    def idle(self, now_ns: int) -> None:
        """A direct-mode read is over and no capture runs (runtime PM may suspend)."""

    # -- buffered capture -------------------------------------------------------------------

    def capture_rate(self, channel: Channel) -> float:
        """Scans per second of a capture not paced by its trigger: the data rate."""
        raise NotImplementedError(f"{self.name} has no data rate")

    def capture_started(self, channels: tuple[Channel, ...]) -> None:
        """The buffer was enabled for ``channels`` (preenable, the first trigger)."""

    def capture_stopped(self, now_ns: int) -> None:
        """The buffer was disabled (postdisable)."""

    def due_scans(self, capture: Capture, now_ns: int, offset_ns: int,
                  manual: bool) -> Iterator[bytes]:
        """The scans due by ``now_ns``, each converted and stamped as the driver does
        (``offset_ns``: the capture's clock minus CLOCK_MONOTONIC; ``manual``: a clock the
        caller moves, where nothing is preempted). Updates the capture's schedule."""
        raise NotImplementedError(f"{self.name} has no buffer")
