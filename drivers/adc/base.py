"""What every ADC backend looks like to a sensor session.

Channels are named as Linux IIO names them, for every backend: ``voltage0`` is input 0
against ground, ``voltage0-voltage1`` is input 0 against input 1. A backend converts one
channel on request (:meth:`AdcBackend.read`) and reports the code, the volts and whether the
code sits at a limit of the converter or its programmable gain amplifier: a saturated sample's
``volts`` is a bound, not a value, and a sensor must not turn it into a position or a range.

Units: volts [V], timestamps CLOCK_MONOTONIC nanoseconds.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import NamedTuple, Protocol

CHANNEL_RE = re.compile(r"^voltage(\d+)(?:-voltage(\d+))?$")


class AdcSample(NamedTuple):
    """One conversion of one channel (a NamedTuple: immutable, and made for every conversion
    at a third of a frozen dataclass's cost)."""

    channel: str          # IIO-style name: "voltage0", "voltage0-voltage1"
    raw: int              # the converter's code, signed where the device is
    volts: float          # (raw + offset) * scale [V]
    saturated: bool       # raw at a limit: volts is a bound, not a measurement
    stamp_mono_ns: int    # end of the conversion, best estimate [CLOCK_MONOTONIC ns]


_new_tuple = tuple.__new__   # a NamedTuple from its fields in order, without its __new__


@dataclass(frozen=True)
class ChannelScale:
    """How a channel's codes become volts, and where they saturate."""

    scale_v: float        # volts per code
    offset: float = 0.0   # codes added before scaling (IIO ``_offset``)
    raw_min: int = 0      # lowest code the converter can report
    raw_max: int = 0      # highest code the converter can report

    def volts(self, raw: int) -> float:
        return (raw + self.offset) * self.scale_v

    def saturated(self, raw: int) -> bool:
        """At the top (or, for a bipolar converter, the bottom) code."""
        return raw >= self.raw_max or (self.raw_min < 0 and raw <= self.raw_min)

    def sample(self, channel: str, raw: int, stamp_mono_ns: int) -> AdcSample:
        # volts() and saturated() written out, the tuple made directly: this runs for every
        # conversion
        return _new_tuple(AdcSample, (
            channel, raw, (raw + self.offset) * self.scale_v,
            raw >= self.raw_max or (self.raw_min < 0 and raw <= self.raw_min), stamp_mono_ns))


def parse_channel(name: str) -> tuple[int, int | None]:
    """``"voltage2"`` -> (2, None); ``"voltage0-voltage1"`` -> (0, 1). ValueError otherwise."""
    match = CHANNEL_RE.match(name)
    if match is None:
        raise ValueError(f"{name!r} is not an ADC channel name (voltageN or voltageN-voltageM)")
    positive = int(match.group(1))
    negative = None if match.group(2) is None else int(match.group(2))
    return positive, negative


class AdcBackend(Protocol):
    """One converter. ``open`` raises :class:`~drivers.errors.TransportError` (or its
    :class:`~drivers.errors.DeviceNotFound`) when the device is absent or the bus fails;
    ``read`` raises ``TransportError`` on a bus error and
    :class:`~drivers.errors.DeviceTimeout` when a conversion never completes."""

    description: str      # for diagnostics, e.g. "ads1115 0x48 on /dev/i2c-1"
    max_rate_sps: float   # conversions per second the converter does as configured

    def open(self) -> None: ...

    def close(self) -> None: ...

    def channels(self) -> tuple[str, ...]: ...

    def scale(self, channel: str) -> ChannelScale: ...

    def read(self, channel: str) -> AdcSample: ...


# An IIO buffer's watermark (buffer0/watermark) as a time, for a session that reads only when
# poll() says so: woken for every 20 ms of scans (5 at 250 SPS), not for each scan
# (iio_buffer_ready: poll() wakes at ``watermark`` queued scans). Each scan keeps its own
# kernel timestamp, so only the latency grows, by 20 ms at most. Not for a session that reads
# at instants of its own (the PSD windows): it keeps the kernel's default of 1. A buffer
# without the attribute (before Linux 4.2) wakes per scan.
WATERMARK_S = 0.02


class StreamingAdc(Protocol):
    """A backend that can also capture one or more channels continuously (IIO buffers)."""

    def start_stream(self, channels: tuple[str, ...], rate_sps: float,
                     watermark_s: float = 0.0) -> None: ...

    def read_stream(self, timeout_s: float) -> list[AdcSample]: ...

    def stop_stream(self) -> None: ...
