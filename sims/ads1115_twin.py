"""A fake I2C bus (smbus2-compatible) and an emulated TI ADS1115 on it.

:class:`FakeSMBus` hosts devices by 7-bit address and speaks for the adapter: every smbus2
call is one transaction, turned into the messages a real adapter puts on the wire (a pointer
write, then a read after a repeated start) and handed to the device at that address when the
message's last bit has crossed the wire at ``clock_hz`` (100 kHz by default, the Raspberry
Pi's; 9 bits per byte plus START, repeated START and STOP; 0 = no wire time). SMBus
word transfers send the **low byte first**, as the SMBus specification defines, so a driver
that reads the ADS1115's big-endian registers with ``read_word_data`` sees them swapped, as it
would on hardware. An address nobody answers raises ``OSError(EREMOTEIO)``: that is what the
Raspberry Pi's ``i2c-bcm2835`` returns for a NACK (``Documentation/i2c/fault-codes.rst``
recommends ENXIO, which other adapters return: pass ``nack_errno`` to model one of those).

:class:`EmulatedAds1115` keeps the register map (pointer register, MSB-first registers,
config reset 0x8583, thresholds 0x8000/0x7FFF) and computes conversions lazily from
CLOCK_MONOTONIC stamps on each access, no thread: a single-shot conversion started by
writing OS = 1 ends (1/DR) x (1 + clock_error) x time_scale later, reading OS = 0 until then;
its code is the input at that instant (``pins.differential``), quantised by the PGA's LSB
and clipped to 0x7FFF / 0x8000 (single-ended inputs clip at 0). Continuous mode (MODE = 0)
converts back to back; the conversion register holds the latest.

Run a driver against it::

    pins = AnalogInputs(); pins.connect(0, lambda t: 1.2)
    bus = FakeSMBus(); bus.attach(0x48, EmulatedAds1115(pins))
    url = bus.publish("adc")             # "sim-i2c://adc", served while bus is open
    adc = Ads1115Adc(url); adc.open(); adc.read("voltage0")

Not modelled, or assumed where the references are silent ([assumption] below): the ALERT/RDY
pin and comparator; a register write of one data byte is ignored [assumption]; reading more
than two bytes repeats the register [assumption]; OS reads 0 throughout continuous mode
[assumption]; writing MODE = 1 abandons a continuous conversion in progress [assumption]; a
config write in continuous mode takes effect after the conversion in progress (as the Linux
driver's "old + new period" wait implies); pin faults apply when the code is computed, which
for continuous mode may be after the conversion's end time; the general call reset (0x06 to
address 0) is honoured. ``time_scale = 0`` makes conversions instant: a bench mode to show
the driver's own cost, not a device behaviour.

The chip reads and writes its registers with :mod:`drivers.adc.ads1115_codec`, the codec the
driver uses (pointer byte, ``[msb, lsb]`` order, config fields, signed conversion code, code
limits): it is not an independent oracle of the register format. What anchors both sides to
the datasheet is the golden vectors in ``tests/drivers/test_ads1115_codec.py``, literal bytes
that test the codec and drive this chip over the fake bus. Its own model is the timing and
the analog side: when a conversion ends, what it samples, rounding and noise.
"""

from __future__ import annotations

import ctypes
import errno
import math
import random
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from drivers.adc import ads1115_codec as codec
from drivers.adc.i2c import register_i2c_handler
from sims.analog import AnalogInputs
from sims.published import Published, PublishedOwner

SCHEME = "sim-i2c"
BLOCK_MAX = 32           # I2C_SMBUS_BLOCK_MAX, as smbus2 enforces
I2C_M_RD = 0x0001
GENERAL_CALL = 0x00
GENERAL_CALL_RESET = 0x06


class I2CDevice(Protocol):
    """A device on the fake bus: what it does with the messages addressed to it."""

    def i2c_write(self, data: bytes) -> None: ...

    def i2c_read(self, length: int) -> bytes: ...


@dataclass(frozen=True)
class I2CMessage:
    """One message seen on the bus, for tests: address, direction, bytes."""

    address: int
    read: bool
    data: bytes


# --- the bus --------------------------------------------------------------------------------

class _Adapter:
    """The state every handle of one fake bus shares."""

    def __init__(self, nack_errno: int, clock_hz: int) -> None:
        self.lock = threading.RLock()
        self.clock_hz = clock_hz
        self.devices: dict[int, I2CDevice] = {}
        self.nack_errno = nack_errno
        self.pending_nacks = 0
        self.removed = False
        self.transcript: deque[I2CMessage] = deque(maxlen=256)
        self.transactions = 0


_published: Published[FakeSMBus] = Published(SCHEME, "I2C bus")


def _open_published(name: str) -> FakeSMBus:
    return _published.owner(name).client()


def published_buses() -> tuple[str, ...]:
    """Names currently served under ``sim-i2c://`` (tests check it is empty afterwards)."""
    return _published.names()


register_i2c_handler(SCHEME, _open_published)


def wait_until_ns(deadline_ns: int) -> None:
    """Block until CLOCK_MONOTONIC reaches ``deadline_ns``, sleeping (never spinning: the
    twins run inside the daemon's process, and a spin holds the GIL every other device
    needs). A sleep overshoots by 50-100 us, as a kernel driver's transfer does too."""
    remaining = deadline_ns - time.monotonic_ns()
    if remaining > 0:
        time.sleep(remaining / 1e9)


def _check_byte(value: int, what: str) -> int:
    if not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise ValueError(f"{what} must be a byte 0..255, got {value!r}")
    return value


class FakeSMBus(PublishedOwner):
    """An smbus2-compatible bus hosting emulated devices; thread safe.

    The object you build owns the bus: faults (:meth:`nack`, :meth:`detach`) and
    :meth:`publish` are its; :meth:`client` hands out further handles (what ``sim-i2c://``
    opens) whose ``close`` closes only themselves. Closing the owner removes the adapter:
    handles still open then fail with ``ENODEV``, like a USB-I2C adapter unplugged.

    ``clock_hz``: SCL frequency; each call blocks for its wire time (a 2-byte register read
    with its pointer write is 48 bits: 480 us at 100 kHz). ``nack_errno``: what an address
    nobody acknowledges raises (EREMOTEIO as i2c-bcm2835, or ENXIO).
    """

    _published = _published

    def __init__(self, nack_errno: int = errno.EREMOTEIO, clock_hz: int = 100_000, *,
                 _adapter: _Adapter | None = None) -> None:
        if clock_hz < 0:
            raise ValueError(f"clock_hz must be >= 0 (0: no wire time), got {clock_hz}")
        self._adapter = _adapter or _Adapter(nack_errno, clock_hz)
        self._owner = _adapter is None
        self._closed = False
        self._published_as: set[str] = set()

    # the owner's side: wiring and faults

    def attach(self, address: int, device: I2CDevice) -> None:
        """Put ``device`` at ``address`` (a replugged chip comes back this way)."""
        if not 0x03 <= address <= 0x77:
            raise ValueError(f"7-bit device addresses are 0x03..0x77, got {address:#x}")
        with self._adapter.lock:
            self._adapter.devices[address] = device

    def detach(self, address: int) -> I2CDevice | None:
        """Remove the device at ``address`` (the chip went away); returns it."""
        with self._adapter.lock:
            return self._adapter.devices.pop(address, None)

    def nack(self, count: int = 1) -> None:
        """The next ``count`` transactions fail with ``OSError(nack_errno)``."""
        with self._adapter.lock:
            self._adapter.pending_nacks += count

    @property
    def transcript(self) -> list[I2CMessage]:
        """The last 256 messages on the bus, oldest first."""
        with self._adapter.lock:
            return list(self._adapter.transcript)

    @property
    def transactions(self) -> int:
        with self._adapter.lock:
            return self._adapter.transactions

    def client(self) -> FakeSMBus:
        """Another handle on this bus (what a driver opening ``sim-i2c://name`` gets)."""
        return FakeSMBus(_adapter=self._adapter)


    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._owner:
            self.unpublish()
            with self._adapter.lock:
                self._adapter.removed = True

    def __enter__(self) -> FakeSMBus:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # the smbus2 interface (``force`` accepted and ignored)

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        return self._transaction(i2c_addr, None, 1)[0]

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self._transaction(i2c_addr, bytes([_check_byte(value, "value")]), 0)

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return self._transaction(i2c_addr, bytes([_check_byte(register, "register")]), 1)[0]

    def write_byte_data(self, i2c_addr: int, register: int, value: int,
                        force: bool | None = None) -> None:
        self._transaction(i2c_addr, bytes([_check_byte(register, "register"),
                                           _check_byte(value, "value")]), 0)

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        """SMBus read word: the first byte on the wire is the LOW byte."""
        low, high = self._transaction(i2c_addr, bytes([_check_byte(register, "register")]), 2)
        return high << 8 | low

    def write_word_data(self, i2c_addr: int, register: int, value: int,
                        force: bool | None = None) -> None:
        """SMBus write word: the low byte goes first."""
        if not 0 <= value <= 0xFFFF:
            raise ValueError(f"word must be 0..0xFFFF, got {value!r}")
        self._transaction(i2c_addr, bytes([_check_byte(register, "register"),
                                           value & 0xFF, value >> 8]), 0)

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int,
                            force: bool | None = None) -> list[int]:
        if not 0 < length <= BLOCK_MAX:
            raise ValueError(f"Desired block length over {BLOCK_MAX} bytes" if length > 0
                             else f"block length must be positive, got {length}")
        return list(self._transaction(i2c_addr, bytes([_check_byte(register, "register")]),
                                      length))

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: list[int],
                             force: bool | None = None) -> None:
        if len(data) > BLOCK_MAX:
            raise ValueError(f"Data length cannot exceed {BLOCK_MAX} bytes")
        payload = bytes([_check_byte(register, "register"),
                         *(_check_byte(b, "data byte") for b in data)])
        self._transaction(i2c_addr, payload, 0)

    def i2c_rdwr(self, *i2c_msgs: object) -> None:
        """smbus2 ``i2c_msg`` objects: writes sent, reads filled in, one transaction."""
        plan: list[tuple[int, bytes | int]] = []
        for msg in i2c_msgs:
            address = msg.addr  # type: ignore[attr-defined]
            if msg.flags & I2C_M_RD:  # type: ignore[attr-defined]
                plan.append((address, msg.len))  # type: ignore[attr-defined]
            else:
                plan.append((address, bytes(msg)))  # type: ignore[call-overload]
        results = self._run(plan)
        for msg, data in zip(i2c_msgs, results, strict=True):
            if data is not None:
                ctypes.memmove(msg.buf, data, len(data))  # type: ignore[attr-defined]

    def transaction(self, address: int, write: bytes | None, read_length: int) -> bytes:
        """One transaction: ``write`` (None: none), then ``read_length`` bytes read (what an
        I2C bridge forwards, :mod:`sims.i2c_bridge`); OSError with the bus's errno."""
        return self._transaction(address, write, read_length)

    # internals

    def _transaction(self, address: int, write: bytes | None, read_length: int) -> bytes:
        """A write (if any), then a read of ``read_length`` after a repeated start."""
        plan: list[tuple[int, bytes | int]] = []
        if write is not None:
            plan.append((address, write))
        if read_length:
            plan.append((address, read_length))
        results = self._run(plan)
        return (results[-1] or b"") if results else b""

    def _run(self, plan: list[tuple[int, bytes | int]]) -> list[bytes | None]:
        """One transaction: each message (address, bytes to write or a length to read) is
        delivered when its last bit has gone over the wire. Returns what each read got."""
        adapter = self._adapter
        with adapter.lock:
            started = time.monotonic_ns()
            bits = 1                                            # START
            if self._closed:
                raise OSError(errno.EBADF, "I2C bus handle is closed")
            if adapter.removed:
                raise OSError(errno.ENODEV, "I2C adapter removed")
            adapter.transactions += 1
            results: list[bytes | None] = []
            for address, what in plan:
                length = what if isinstance(what, int) else len(what)
                general_call = address == GENERAL_CALL and not isinstance(what, int)
                if adapter.pending_nacks > 0 or (address not in adapter.devices
                                                 and not general_call):
                    self._pace(started, bits + 10)              # the address byte, NACKed
                    adapter.pending_nacks = max(0, adapter.pending_nacks - 1)
                    code = adapter.nack_errno
                    raise OSError(code, f"{errno.errorcode[code]}: no ACK from {address:#04x}")
                bits += 10 + 9 * length                         # address + data, Sr or STOP
                self._pace(started, bits)
                if isinstance(what, int):
                    data = bytes(adapter.devices[address].i2c_read(what))
                    adapter.transcript.append(I2CMessage(address, True, data))
                    results.append(data)
                    continue
                adapter.transcript.append(I2CMessage(address, False, what))
                if general_call:
                    self._general_call(what)
                else:
                    adapter.devices[address].i2c_write(what)
                results.append(None)
            return results

    def _pace(self, started_ns: int, bits: int) -> None:
        if self._adapter.clock_hz:
            wait_until_ns(started_ns + round(bits * 1e9 / self._adapter.clock_hz))

    def _general_call(self, write: bytes) -> None:
        resettable = [d for d in self._adapter.devices.values() if hasattr(d, "reset")]
        if not resettable:
            code = self._adapter.nack_errno
            raise OSError(code, f"{errno.errorcode[code]}: nobody acknowledged the general call")
        if write == bytes([GENERAL_CALL_RESET]):
            for device in resettable:
                device.reset()  # type: ignore[attr-defined]


# --- the ADS1115 ----------------------------------------------------------------------------

@dataclass(frozen=True)
class _Conversion:
    start_ns: int
    period_ns: int
    mux: int
    pga: int


class EmulatedAds1115:
    """The ADS1115's register map and conversion timing, driven by ``pins``; thread safe.

    ``clock_error``: the internal oscillator's error as a fraction (the datasheet allows
    +-10 %): a conversion lasts (1/DR) x (1 + clock_error) x ``time_scale``. ``noise_lsb``:
    RMS noise added to each code (``seed`` seeds it). ``clock``: CLOCK_MONOTONIC ns, injectable
    for tests that step time by hand.

    Faults: :meth:`hang` (a conversion never finishes: OS stays 0); :meth:`reset` (power-on
    state, as after a supply glitch or a general call reset).
    """

    def __init__(self, pins: AnalogInputs, clock_error: float = 0.0, seed: int = 0,
                 time_scale: float = 1.0, noise_lsb: float = 0.0,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        if not -1.0 < clock_error < 1.0:
            raise ValueError(f"clock_error is a fraction (datasheet: within +-0.10), "
                             f"got {clock_error}")
        if time_scale < 0:
            raise ValueError(f"time_scale must be >= 0, got {time_scale}")
        self.pins = pins
        self.clock_error = clock_error
        self.time_scale = time_scale
        self.noise_lsb = noise_lsb
        self._rng = random.Random(seed)
        self._clock = clock
        self._lock = threading.RLock()
        self._hung = False
        self.conversions = 0          # completed, for tests
        self.last_end_ns: int | None = None   # when the latest code was sampled
        self.reset()

    # faults and inspection

    def reset(self) -> None:
        """Power-on state: config 0x8583, thresholds 0x8000/0x7FFF, pointer 0, no conversion."""
        with self._lock:
            self._config = codec.RESET_CONFIG & ~codec.OS_BIT
            self._lo = codec.RESET_LO_THRESH
            self._hi = codec.RESET_HI_THRESH
            self._pointer = codec.REG_CONVERSION
            self._code = 0
            self._conversion: _Conversion | None = None
            self._continuous = False
            self._next: _Conversion | None = None   # settings for continuous mode's next

    def hang(self, hung: bool = True) -> None:
        """While hung, no conversion completes (OS stays 0); ``hang(False)`` resumes."""
        with self._lock:
            self._advance(self._clock())
            self._hung = hung
            if not hung and self._conversion is not None:
                # a conversion that was stuck restarts now rather than ending in the past
                self._conversion = _Conversion(self._clock(), self._conversion.period_ns,
                                               self._conversion.mux, self._conversion.pga)

    def period_ns(self, dr: int) -> int:
        """How long one conversion lasts at DR code ``dr``, in this chip's time."""
        rate = codec.DATA_RATES_SPS[dr]
        return round(1e9 / rate * (1.0 + self.clock_error) * self.time_scale)

    @property
    def busy(self) -> bool:
        with self._lock:
            self._advance(self._clock())
            return self._conversion is not None

    # the I2CDevice side

    def i2c_write(self, data: bytes) -> None:
        if not data:
            return
        with self._lock:
            self._pointer, value = codec.decode_write(data)
            if value is None:
                return          # pointer only (or one data byte: ignored, [assumption])
            if self._pointer == codec.REG_CONFIG:
                self._write_config(value)
            elif self._pointer == codec.REG_LO_THRESH:
                self._lo = value
            elif self._pointer == codec.REG_HI_THRESH:
                self._hi = value
            # the conversion register is read only: writes are ignored

    def i2c_read(self, length: int) -> bytes:
        with self._lock:
            pair = bytes(self._register_bytes(self._pointer))
        return (pair * (length // 2 + 1))[:length]

    # internals

    def _register_bytes(self, pointer: int) -> list[int]:
        """The ``[msb, lsb]`` a read of register ``pointer`` returns now."""
        now = self._clock()
        self._advance(now)
        if pointer == codec.REG_CONVERSION:
            return codec.encode_conversion(self._code)
        if pointer == codec.REG_CONFIG:
            idle = self._conversion is None
            return codec.word_to_bytes(self._config | (codec.OS_BIT if idle else 0))
        return codec.word_to_bytes(self._lo if pointer == codec.REG_LO_THRESH else self._hi)

    def _write_config(self, word: int) -> None:
        now = self._clock()
        self._advance(now)
        self._config = word & ~codec.OS_BIT
        config = codec.Ads1115Config.decode(word)
        settings = _Conversion(now, self.period_ns(config.dr), config.mux, config.pga)
        if config.single_shot:
            if self._continuous:        # leaving continuous mode: [assumption] abandon
                self._continuous = False
                self._conversion = None
                self._next = None
            if config.os and self._conversion is None:
                self._conversion = settings
            return                      # OS = 1 during a conversion has no effect
        if self._continuous and self._conversion is not None:
            self._next = settings       # takes effect after the conversion in progress
        else:
            self._continuous = True
            self._conversion = settings
            self._next = None

    def _advance(self, now: int) -> None:
        """Complete every conversion that has ended by ``now``."""
        while self._conversion is not None and not self._hung:
            conv = self._conversion
            end = conv.start_ns + conv.period_ns
            if now < end:
                return
            if not self._continuous:
                self._complete(conv, end)
                self._conversion = None
                return
            if self._next is not None:
                self._complete(conv, end)
                self._conversion = _Conversion(end, self._next.period_ns, self._next.mux,
                                               self._next.pga)
                self._next = None
                continue
            if conv.period_ns == 0:     # instant bench mode: a fresh code on every access
                self._complete(conv, now)
                return
            periods = (now - conv.start_ns) // conv.period_ns
            last_end = conv.start_ns + periods * conv.period_ns
            self._complete(conv, last_end)
            self.conversions += periods - 1
            self._conversion = _Conversion(last_end, conv.period_ns, conv.mux, conv.pga)
            return

    def _complete(self, conv: _Conversion, end_ns: int) -> None:
        positive, negative = codec.MUX_PINS[conv.mux]
        volts = self.pins.differential(positive, negative, end_ns)
        code = volts / codec.lsb_volts(conv.pga)
        if self.noise_lsb > 0:
            code += self._rng.gauss(0.0, self.noise_lsb)
        code = math.floor(code + 0.5) if math.isfinite(code) else (
            codec.RAW_MAX if code > 0 else codec.RAW_MIN)
        low, high = codec.code_limits(conv.mux)
        self._code = max(low, min(high, code))
        self.conversions += 1
        self.last_end_ns = end_ns
