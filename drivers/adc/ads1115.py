"""TI ADS1115: 16-bit delta-sigma ADC on I2C, register by register (smbus2-style bus).

Registers (a pointer byte selects one; every register is 16 bits, **MSB first**)::

    0x00 conversion (read only)   two's complement; single-ended inputs use 0..0x7FFF
    0x01 config                    reset 0x8583
    0x02 lo_thresh                 reset 0x8000
    0x03 hi_thresh                 reset 0x7FFF

Config register::

    bit  15     OS         write 1: start a single-shot conversion; read 0 busy, 1 idle
    bits 14:12  MUX        000 AIN0-AIN1 (reset), 001 AIN0-AIN3, 010 AIN1-AIN3,
                           011 AIN2-AIN3, 100..111 AIN0..AIN3 against GND
    bits 11:9   PGA        000 +-6.144, 001 +-4.096, 010 +-2.048 (reset), 011 +-1.024,
                           100 +-0.512, 101..111 +-0.256 V
    bit  8      MODE       0 continuous, 1 single-shot / power-down (reset)
    bits 7:5    DR         8, 16, 32, 64, 128 (reset), 250, 475, 860 samples per second
    bit  4      COMP_MODE  0 traditional (reset), 1 window
    bit  3      COMP_POL   0 ALERT/RDY active low (reset), 1 active high
    bit  2      COMP_LAT   0 non-latching (reset), 1 latching
    bits 1:0    COMP_QUE   assert after 1/2/4 conversions, 11 comparator disabled (reset)

Sources: psd-adc.md section 3 (the Linux ``ti-ads1015.c`` driver and a flattened datasheet;
the reset value 0x8583 is [unsourced] there, but it decodes to exactly the documented
defaults). Conversion time is one period, 1/DR; the oscillator is good to +-10 %, so like
Linux we wait 1/DR x 1.1 before looking.

Byte order: the registers travel MSB first. SMBus *word* transfers are little-endian, so
``read_word_data`` returns the bytes swapped: use I2C block transfers ``[msb, lsb]``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from drivers.adc.base import AdcSample, ChannelScale
from drivers.adc.i2c import I2CBus, bus_label, describe_errno, is_gone, is_nack, open_i2c_bus
from drivers.errors import DeviceNotFound, DeviceTimeout, ProtocolError, TransportError

# --- the codec: constants and pure functions -----------------------------------------------

ADDRESSES = {0x48: "ADDR to GND", 0x49: "ADDR to VDD", 0x4A: "ADDR to SDA", 0x4B: "ADDR to SCL"}

REG_CONVERSION = 0x00
REG_CONFIG = 0x01
REG_LO_THRESH = 0x02
REG_HI_THRESH = 0x03
POINTER_MASK = 0x03

RESET_CONFIG = 0x8583
RESET_LO_THRESH = 0x8000
RESET_HI_THRESH = 0x7FFF

OS_BIT = 1 << 15
MUX_SHIFT = 12
PGA_SHIFT = 9
MODE_BIT = 1 << 8          # 1 = single-shot / power-down
DR_SHIFT = 5
COMP_MODE_BIT = 1 << 4     # 1 = window comparator
COMP_POL_BIT = 1 << 3      # 1 = ALERT/RDY active high
COMP_LAT_BIT = 1 << 2      # 1 = latching
COMP_QUE_MASK = 0b11
COMP_QUE_DISABLE = 0b11

# MUX code <-> IIO channel name, in the Linux driver's scan order (index = code).
MUX_CHANNELS = (
    "voltage0-voltage1", "voltage0-voltage3", "voltage1-voltage3", "voltage2-voltage3",
    "voltage0", "voltage1", "voltage2", "voltage3",
)
MUX = {name: code for code, name in enumerate(MUX_CHANNELS)}
# MUX code -> (positive pin, negative pin or None for GND)
MUX_PINS = ((0, 1), (0, 3), (1, 3), (2, 3), (0, None), (1, None), (2, None), (3, None))

PGA_FULL_SCALE_V = (6.144, 4.096, 2.048, 1.024, 0.512, 0.256, 0.256, 0.256)
DATA_RATES_SPS = (8, 16, 32, 64, 128, 250, 475, 860)

RAW_MAX = 0x7FFF
RAW_MIN = -0x8000
CLOCK_TOLERANCE = 0.10     # internal oscillator, +-10 %
WAIT_FACTOR = 1.0 + CLOCK_TOLERANCE   # Linux waits one period + 10 %


def pga_code(full_scale_v: float) -> int:
    """The PGA code for a full scale in volts (0.256 V -> 5, the first of 5..7)."""
    for code, value in enumerate(PGA_FULL_SCALE_V):
        if abs(value - full_scale_v) < 1e-9:
            return code
    choices = ", ".join(f"{v:g}" for v in PGA_FULL_SCALE_V[:6])
    raise ValueError(f"ADS1115 full scale must be one of {choices} V, got {full_scale_v}")


def dr_code(rate_sps: float) -> int:
    """The DR code for a data rate in samples per second."""
    if rate_sps in DATA_RATES_SPS:
        return DATA_RATES_SPS.index(int(rate_sps))
    choices = ", ".join(str(r) for r in DATA_RATES_SPS)
    raise ValueError(f"ADS1115 data rate must be one of {choices} SPS, got {rate_sps}")


def mux_code(channel: str) -> int:
    """The MUX code for an IIO channel name; ValueError for a pair the chip cannot select."""
    try:
        return MUX[channel]
    except KeyError:
        raise ValueError(f"the ADS1115 has no channel {channel!r}; "
                         f"one of {', '.join(MUX_CHANNELS)}") from None


@dataclass(frozen=True)
class Ads1115Config:
    """The config register, field by field (codes, not values). Defaults = the reset state.

    ``os`` written: True starts a single-shot conversion; read back: True = idle.
    """

    os: bool = True
    mux: int = 0                  # MUX code, see MUX_CHANNELS
    pga: int = 2                  # PGA code, see PGA_FULL_SCALE_V
    single_shot: bool = True      # MODE bit
    dr: int = 4                   # DR code, see DATA_RATES_SPS
    comp_window: bool = False     # COMP_MODE
    comp_active_high: bool = False  # COMP_POL
    comp_latching: bool = False   # COMP_LAT
    comp_que: int = COMP_QUE_DISABLE

    def __post_init__(self) -> None:
        for name, value, top in (("mux", self.mux, 7), ("pga", self.pga, 7),
                                 ("dr", self.dr, 7), ("comp_que", self.comp_que, 3)):
            if not 0 <= value <= top:
                raise ValueError(f"config field {name} must be 0..{top}, got {value}")

    @classmethod
    def for_single_shot(cls, channel: str, full_scale_v: float,
                        data_rate_sps: float) -> Ads1115Config:
        """Start one conversion of ``channel``; comparator disabled."""
        return cls(os=True, mux=mux_code(channel), pga=pga_code(full_scale_v),
                   single_shot=True, dr=dr_code(data_rate_sps))

    @property
    def channel(self) -> str:
        return MUX_CHANNELS[self.mux]

    @property
    def full_scale_v(self) -> float:
        return PGA_FULL_SCALE_V[self.pga]

    @property
    def data_rate_sps(self) -> int:
        return DATA_RATES_SPS[self.dr]

    def encode(self) -> int:
        return ((OS_BIT if self.os else 0) | self.mux << MUX_SHIFT | self.pga << PGA_SHIFT
                | (MODE_BIT if self.single_shot else 0) | self.dr << DR_SHIFT
                | (COMP_MODE_BIT if self.comp_window else 0)
                | (COMP_POL_BIT if self.comp_active_high else 0)
                | (COMP_LAT_BIT if self.comp_latching else 0) | self.comp_que)

    @classmethod
    def decode(cls, word: int) -> Ads1115Config:
        if not 0 <= word <= 0xFFFF:
            raise ValueError(f"a config word is 16 bits, got {word:#x}")
        return cls(os=bool(word & OS_BIT), mux=word >> MUX_SHIFT & 0b111,
                   pga=word >> PGA_SHIFT & 0b111, single_shot=bool(word & MODE_BIT),
                   dr=word >> DR_SHIFT & 0b111, comp_window=bool(word & COMP_MODE_BIT),
                   comp_active_high=bool(word & COMP_POL_BIT),
                   comp_latching=bool(word & COMP_LAT_BIT), comp_que=word & COMP_QUE_MASK)


def word_to_bytes(word: int) -> list[int]:
    """A 16-bit register value as the chip sends and expects it: ``[msb, lsb]``."""
    return [word >> 8 & 0xFF, word & 0xFF]


def bytes_to_word(data: list[int] | bytes) -> int:
    """``[msb, lsb]`` -> unsigned 16-bit value."""
    if len(data) != 2:
        raise ProtocolError(f"expected a 2-byte register, got {len(data)} bytes")
    return data[0] << 8 | data[1]


def to_signed(word: int) -> int:
    """Unsigned 16-bit -> two's complement code."""
    return word - 0x10000 if word & 0x8000 else word


def from_signed(code: int) -> int:
    """Two's complement code -> unsigned 16-bit value."""
    return code & 0xFFFF


def lsb_volts(pga: int) -> float:
    """Volts per code for a PGA code (125 uV at +-4.096 V)."""
    return PGA_FULL_SCALE_V[pga] / 32768


def code_to_volts(code: int, pga: int) -> float:
    return code * lsb_volts(pga)


def conversion_time_s(data_rate_sps: float) -> float:
    """One conversion, nominal: 1/DR (125 ms at 8 SPS, 1.163 ms at 860 SPS)."""
    return 1.0 / data_rate_sps


def conversion_wait_s(data_rate_sps: float) -> float:
    """How long to wait before the first look: 1/DR + 10 % for the oscillator."""
    return WAIT_FACTOR / data_rate_sps


def channel_scale(channel: str, pga: int) -> ChannelScale:
    """Differential channels are bipolar; single-ended ones use 0..0x7FFF only."""
    single_ended = MUX_PINS[mux_code(channel)][1] is None
    return ChannelScale(scale_v=lsb_volts(pga), raw_min=0 if single_ended else RAW_MIN,
                        raw_max=RAW_MAX)


# --- the backend ----------------------------------------------------------------------------

TIMEOUT_WAITS = 4          # give up after this many conversion waits without OS = 1
POLLS_PER_PERIOD = 10      # re-poll every tenth of a period once late


class Ads1115Adc:
    """One ADS1115 on an I2C bus, one single-shot conversion per :meth:`read`.

    ``read(channel)`` writes the config (OS = 1, the channel's MUX, the PGA, single-shot, the
    data rate, comparator disabled) as ``[msb, lsb]`` to register 0x01, sleeps one conversion
    wait (1/DR x 1.1), polls the config register until OS reads 1 (idle), then reads the
    conversion register. It checks the config read back matches what it wrote (a chip reset
    by a supply glitch reads 0x8583 and would otherwise hand back a stale code). No
    conversion after ``TIMEOUT_WAITS`` waits is :class:`~drivers.errors.DeviceTimeout`.

    Stamp: the end of the conversion, estimated as the middle of the interval allowed both by
    the polls (after the last busy one began, before the idle one returned) and by the
    oscillator tolerance (start + 0.9/DR .. start + 1.1/DR, the start being the return of
    the config write): +-10 % of a period at worst.
    The code is the average of the input over that last period (delta-sigma).

    Single-ended codes are 0..0x7FFF (``raw_min`` 0): a real chip may return a few negative
    codes for an input just below ground; they are passed on, not flagged.

    What it does not do: the ALERT/RDY pin (no GPIO interrupt: conversion-ready is polled),
    the comparator and its threshold registers (always disabled), continuous mode (every
    read is single-shot, so switching channels costs nothing extra), bus locking between
    processes (each smbus call is atomic in the kernel; our sequence is not, but it only
    touches our own address).
    """

    def __init__(self, bus_spec: str, address: int = 0x48, full_scale_v: float = 4.096,
                 data_rate_sps: int = 860, open_bus: Callable[[str], I2CBus] = open_i2c_bus,
                 sleep: Callable[[float], None] = time.sleep,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        if address not in ADDRESSES:
            raise ValueError(f"ADS1115 address must be one of "
                             f"{', '.join(f'{a:#04x}' for a in ADDRESSES)}, got {address:#x}")
        self.bus_spec = bus_spec
        self.address = address
        self.pga = pga_code(full_scale_v)
        self.dr = dr_code(data_rate_sps)
        self.full_scale_v = PGA_FULL_SCALE_V[self.pga]
        self.data_rate_sps = DATA_RATES_SPS[self.dr]
        self.description = f"ads1115 {address:#04x} on {bus_label(bus_spec)}"
        self.max_rate_sps = float(self.data_rate_sps)
        self._open_bus = open_bus
        self._sleep = sleep
        self._clock = clock
        self._bus: I2CBus | None = None
        self._lock = threading.Lock()
        period = conversion_time_s(self.data_rate_sps)
        self._period_ns = round(period * 1e9)
        self._wait_ns = round(conversion_wait_s(self.data_rate_sps) * 1e9)
        self._poll_s = period / POLLS_PER_PERIOD

    # lifecycle

    def open(self) -> None:
        """Open the bus and check the chip acknowledges a read of its config register."""
        with self._lock:
            if self._bus is not None:
                return
            bus = self._open_bus(self.bus_spec)
            try:
                bus.read_i2c_block_data(self.address, REG_CONFIG, 2)
            except OSError as exc:
                bus.close()
                where = f"{self.address:#04x} on {bus_label(self.bus_spec)}"
                if is_nack(exc) or is_gone(exc):
                    raise DeviceNotFound(f"no ADS1115 at {where} ({describe_errno(exc)})") from exc
                raise TransportError(f"ADS1115 at {where}: {describe_errno(exc)}") from exc
            self._bus = bus

    def close(self) -> None:
        with self._lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            bus.close()

    def __enter__(self) -> Ads1115Adc:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # the AdcBackend interface

    def channels(self) -> tuple[str, ...]:
        return MUX_CHANNELS

    def scale(self, channel: str) -> ChannelScale:
        return channel_scale(channel, self.pga)

    def read(self, channel: str) -> AdcSample:
        """Convert ``channel`` once (blocks about 1/DR x 1.1)."""
        config = Ads1115Config.for_single_shot(channel, self.full_scale_v, self.data_rate_sps)
        scale = self.scale(channel)
        with self._lock:
            bus = self._bus
            if bus is None:
                raise TransportError(f"{self.description} is not open")
            written = config.encode()
            t_write = self._clock()
            self._io("the config write", bus.write_i2c_block_data,
                     self.address, REG_CONFIG, word_to_bytes(written))
            t_written = self._clock()
            status, last_busy_ns, idle_seen_ns = self._wait_idle(bus, t_written)
            if status & ~OS_BIT != written & ~OS_BIT:
                raise ProtocolError(
                    f"{self.description}: config reads back {status:#06x} after writing "
                    f"{written:#06x} (chip reset, or not an ADS1115)")
            raw = to_signed(bytes_to_word(self._io(
                "the conversion read", bus.read_i2c_block_data, self.address,
                REG_CONVERSION, 2)))
        stamp = self._estimate_end(t_write, t_written, last_busy_ns, idle_seen_ns)
        return scale.sample(channel, raw, stamp)

    # internals

    def _wait_idle(self, bus: I2CBus, t_written: int) -> tuple[int, int | None, int]:
        """Poll until OS = 1: (config word, start of the last busy poll, end of the idle one)."""
        self._sleep_until(t_written + self._wait_ns)
        deadline = t_written + TIMEOUT_WAITS * self._wait_ns
        last_busy: int | None = None
        while True:
            before = self._clock()
            status = bytes_to_word(self._io("the status poll", bus.read_i2c_block_data,
                                            self.address, REG_CONFIG, 2))
            after = self._clock()
            if status & OS_BIT:
                return status, last_busy, after
            last_busy = before
            if after > deadline:   # the poll that found it busy came after the deadline
                raise DeviceTimeout(
                    f"{self.description}: conversion not done after "
                    f"{(after - t_written) / 1e6:.1f} ms ({TIMEOUT_WAITS} x "
                    f"{self._wait_ns / 1e6:.3f} ms); OS still 0")
            self._sleep(self._poll_s)

    def _sleep_until(self, target_ns: int) -> None:
        remaining = target_ns - self._clock()
        if remaining > 0:
            self._sleep(remaining / 1e9)

    def _estimate_end(self, t_write: int, t_written: int, last_busy: int | None,
                      idle_seen: int) -> int:
        # The conversion starts at the write's last ACK, just before the call returns: take
        # t_written as the start (the STOP bit and the syscall's return come after it).
        poll_lo = t_write if last_busy is None else last_busy
        poll_hi = idle_seen
        low = max(poll_lo, t_written + round(self._period_ns * (1 - CLOCK_TOLERANCE)))
        high = min(poll_hi, t_written + round(self._period_ns * (1 + CLOCK_TOLERANCE)))
        if low > high:    # the polls contradict the datasheet tolerance: trust the polls
            low, high = poll_lo, poll_hi
        return (low + high) // 2

    def _io(self, what: str, function: Callable[..., list[int] | None],
            *args: object) -> list[int]:
        try:
            result = function(*args)
        except OSError as exc:
            if is_gone(exc):
                raise DeviceNotFound(
                    f"{self.description}: {what} failed, bus gone ({describe_errno(exc)})"
                ) from exc
            if is_nack(exc):
                raise TransportError(
                    f"ADS1115 at {self.address:#04x} on {bus_label(self.bus_spec)} did not "
                    f"acknowledge {what} ({describe_errno(exc)})") from exc
            raise TransportError(
                f"{self.description}: {what} failed ({describe_errno(exc)})") from exc
        return [] if result is None else list(result)
