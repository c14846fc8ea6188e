"""Microchip MCP3008: 10-bit SAR ADC, 8 inputs, on SPI (spidev-style device).

One conversion is one 3-byte transaction (SPI mode 0, MSB first)::

    MOSI  0000 0001   S D2 D1 D0 xxxx   xxxx xxxx     start bit, SGL/DIFF + channel
    MISO  ???? ????   ???? ?0 B9 B8     B7 .. B0      '?' = not driven, 0 = the null bit

The chip ignores zeros until the first 1 (start), reads SGL/DIFF and D2..D0, samples during
the next clock, drives a null bit (0) and then B9..B0 MSB first. Code = 1024 x Vin / Vref,
0..1023 (pseudo-differential inputs: a pair whose IN- is above IN+ reads 0).

Differential pairs (SGL = 0): D2..D0 is the positive input; the negative one is its
neighbour (000 CH0+/CH1-, 001 CH1+/CH0-, 010 CH2+/CH3-, ... 111 CH7+/CH6-), IIO names
``voltage0-voltage1``, ``voltage1-voltage0``, ...

Sources: psd-adc.md section 4 (userspace framing and the kernel ``mcp320x.c`` framing).
Limits [unsourced, DS21295 as quoted there and in the brief]: SCLK <= 3.6 MHz and 200 ksps at
VDD = 5 V, 1.35 MHz and 75 ksps at 2.7 V; between the two we interpolate linearly
[assumption].
"""

from __future__ import annotations

import errno
import threading
import time
from collections.abc import Callable

from drivers.adc.base import AdcSample, ChannelScale, parse_channel
from drivers.adc.spi import SpiDevice, device_label, open_spi_device
from drivers.errors import DeviceNotFound, ProtocolError, TransportError

# --- the codec ------------------------------------------------------------------------------

START_BYTE = 0x01
SINGLE_ENDED = 0x80
NULL_BIT = 0x04          # rx[1] bit 2: the chip drives it low before B9
RAW_MAX = 1023
CODES = 1024
FRAME_BITS = 24
SAMPLE_END_BIT = 13      # the sample window closes after this many clocks of the frame

SINGLE_CHANNELS = tuple(f"voltage{n}" for n in range(8))
DIFF_CHANNELS = tuple(f"voltage{n}-voltage{n ^ 1}" for n in range(8))
CHANNELS = SINGLE_CHANNELS + DIFF_CHANNELS

VDD_LOW_V, VDD_HIGH_V = 2.7, 5.0
MAX_CLOCK_HZ = {VDD_LOW_V: 1_350_000, VDD_HIGH_V: 3_600_000}    # [unsourced]
MAX_RATE_SPS = {VDD_LOW_V: 75_000, VDD_HIGH_V: 200_000}         # [unsourced]


def _interpolate(table: dict[float, int], vdd_v: float) -> float:
    if not VDD_LOW_V <= vdd_v <= 5.5:
        raise ValueError(f"MCP3008 VDD must be 2.7..5.5 V, got {vdd_v}")
    low, high = table[VDD_LOW_V], table[VDD_HIGH_V]
    fraction = min(1.0, (vdd_v - VDD_LOW_V) / (VDD_HIGH_V - VDD_LOW_V))
    return low + (high - low) * fraction


def max_clock_hz(vdd_v: float) -> float:
    """Highest rated SCLK at ``vdd_v`` (3.6 MHz at 5 V, 1.35 MHz at 2.7 V, linear between)."""
    return _interpolate(MAX_CLOCK_HZ, vdd_v)


def max_rate_sps(vdd_v: float) -> float:
    """Highest rated sample rate at ``vdd_v`` (200 ksps at 5 V, 75 ksps at 2.7 V)."""
    return _interpolate(MAX_RATE_SPS, vdd_v)


def channel_select(channel: str) -> tuple[bool, int]:
    """``(single_ended, D2..D0)`` for an IIO channel name; ValueError if the chip has none."""
    positive, negative = parse_channel(channel)
    if positive > 7 or (negative is not None and negative != positive ^ 1):
        raise ValueError(f"the MCP3008 has no channel {channel!r}: voltage0..voltage7 or an "
                         f"adjacent pair ({', '.join(DIFF_CHANNELS)})")
    return negative is None, positive


def channel_pins(single_ended: bool, select: int) -> tuple[int, int | None]:
    """The (positive, negative or None = ground) inputs a request selects."""
    return (select, None) if single_ended else (select, select ^ 1)


def request(channel: str) -> bytes:
    """The 3 bytes that convert ``channel``: ``[0x01, SGL | D2 D1 D0 << 4, 0x00]``."""
    single_ended, select = channel_select(channel)
    return bytes([START_BYTE, (SINGLE_ENDED if single_ended else 0) | select << 4, 0x00])


def parse_reply(rx: bytes | list[int]) -> int:
    """The 10-bit code from a 3-byte reply; ProtocolError when no MCP3008 could have sent it.

    A MISO line pulled high with no chip driving it reads all ones, which puts a 1 where the
    null bit must be 0. A line pulled low reads code 0, which is a valid reading at ground:
    that case cannot be told from the reply.
    """
    if len(rx) != 3:
        raise ProtocolError(f"MCP3008 reply must be 3 bytes, got {len(rx)}")
    if rx[1] & NULL_BIT:
        if rx[1] & 0x07 == 0x07 and rx[2] == 0xFF:
            raise ProtocolError("no MCP3008 answering (MISO reads all ones)")
        raise ProtocolError(f"MCP3008 reply {bytes(rx).hex(' ')} has the null bit set "
                            "(wrong SPI mode, or not an MCP3008)")
    return (rx[1] & 0x03) << 8 | rx[2]


# --- the backend ----------------------------------------------------------------------------

class Mcp3008Adc:
    """One MCP3008 on a spidev-style device; one 3-byte transaction per :meth:`read`.

    ``vref_v`` sets the scale (Vref / 1024 per code); ``vdd_v`` (default: ``vref_v``, as on
    boards that tie VREF to VDD) sets the rated clock, and a ``speed_hz`` above it is refused:
    above it the chip returns wrong codes without any sign of it. Codes are 0..1023 and only
    the top is a saturation: 0 is a valid reading at ground (and also what an input below
    ground, or a pair with IN- above IN+, reads).

    ``max_rate_sps`` is what the clock allows: ``speed_hz / 24`` bits per transaction, capped
    at the rated rate for VDD. The stamp is the end of the sample window (13 clocks into the
    frame), placed inside the interval the ``xfer2`` call spans.

    :meth:`open` converts channel 0 once to check a chip answers: a MISO line that reads all
    ones is :class:`~drivers.errors.DeviceNotFound`. Not done: other SPI modes than 0, the
    LSB-first repeat of the code that further clocks would return (a free integrity check
    for a 4th byte), a minimum-clock check (the hold capacitor droops below ~10 kHz).
    """

    def __init__(self, spi_spec: str, vref_v: float = 3.3, speed_hz: int = 1_000_000,
                 open_device: Callable[[str, int, int], SpiDevice] = open_spi_device,
                 vdd_v: float | None = None,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        vdd = vref_v if vdd_v is None else vdd_v
        rated_clock = max_clock_hz(vdd)
        if not 0 < vref_v <= vdd:
            raise ValueError(f"MCP3008 Vref must be in (0, VDD = {vdd} V], got {vref_v}")
        if not 0 < speed_hz <= rated_clock:
            raise ValueError(f"MCP3008 SCLK at VDD {vdd} V is rated up to "
                             f"{rated_clock / 1e6:.2f} MHz [unsourced], got {speed_hz} Hz")
        self.spi_spec = spi_spec
        self.vref_v = vref_v
        self.vdd_v = vdd
        self.speed_hz = speed_hz
        self.description = f"mcp3008 on {device_label(spi_spec)}"
        self.max_rate_sps = min(speed_hz / FRAME_BITS, max_rate_sps(vdd))
        self._scale = ChannelScale(scale_v=vref_v / CODES, raw_min=0, raw_max=RAW_MAX)
        self._open_device = open_device
        self._clock = clock
        self._device: SpiDevice | None = None
        self._lock = threading.Lock()
        self._bit_ns = 1e9 / speed_hz

    def open(self) -> None:
        with self._lock:
            if self._device is not None:
                return
            device = self._open_device(self.spi_spec, self.speed_hz, 0)
            try:
                self._convert(device, SINGLE_CHANNELS[0])
            except ProtocolError as exc:
                device.close()
                raise DeviceNotFound(f"{self.description}: {exc}") from exc
            except BaseException:
                device.close()
                raise
            self._device = device

    def close(self) -> None:
        with self._lock:
            device, self._device = self._device, None
        if device is not None:
            device.close()

    def __enter__(self) -> Mcp3008Adc:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def channels(self) -> tuple[str, ...]:
        return CHANNELS

    def scale(self, channel: str) -> ChannelScale:
        channel_select(channel)
        return self._scale

    def read(self, channel: str) -> AdcSample:
        with self._lock:
            device = self._device
            if device is None:
                raise TransportError(f"{self.description} is not open")
            raw, stamp = self._convert(device, channel)
        return self._scale.sample(channel, raw, stamp)

    def _convert(self, device: SpiDevice, channel: str) -> tuple[int, int]:
        tx = list(request(channel))
        before = self._clock()
        try:
            rx = device.xfer2(tx)
        except OSError as exc:
            name = errno.errorcode.get(exc.errno or 0, str(exc.errno))
            if exc.errno in (errno.ENODEV, errno.ENOENT):
                raise DeviceNotFound(f"{self.description} gone ({name})") from exc
            raise TransportError(f"{self.description}: transfer failed ({name}: {exc})") from exc
        after = self._clock()
        raw = parse_reply(rx)
        low = before + round(SAMPLE_END_BIT * self._bit_ns)
        high = after - round((FRAME_BITS - SAMPLE_END_BIT) * self._bit_ns)
        stamp = (low + high) // 2 if low <= high else (before + after) // 2
        return raw, stamp
