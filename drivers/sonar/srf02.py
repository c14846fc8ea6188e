"""Devantech SRF02 serial command protocol: codec with no I/O.

Line: 9600 baud, 8 data bits, no parity, 2 stop bits, TTL. Up to 16 sensors (addresses 0..15)
share one line; a sensor's Tx is high impedance unless it is answering.

Host -> sensor, always two bytes: ``[address, command]``.

    0x50 / 0x51 / 0x52   range, result in inches / cm / microseconds (read it with 0x5E)
    0x53 / 0x54          range in inches / cm and transmit the 2-byte result when done
    0x55                 range in microseconds + transmit (unconfirmed, sonar.md open q. 1)
    0x56 .. 0x58         fake ranging (no burst) in / cm / us
    0x5C                 8-cycle 40 kHz burst only
    0x5D                 get version: 1 byte reply
    0x5E                 get range: 2 bytes, high byte first
    0xA0 0xAA 0xA5 new   change address (4 commands in sequence)

Sensor -> host: 1 byte (version) or 2 bytes big-endian (range).

The driver uses only confirmed commands: 0x50..0x52 then 0x5E after the ranging time, and
0x5D to verify the sensor is there; auto-transmit (0x53/0x54) is offered for in/cm.
A result of 0 means no echo was detected (decision: the SRF02 reports 0, like the SRF08).
Distances computed by the sensor use Devantech's factors (58 us/cm, 148 us/in).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.sonar.maxbotix import INCH
from drivers.sonar.sound import assumed_speed

MAX_ADDRESS = 15

RANGE_IN = 0x50
RANGE_CM = 0x51
RANGE_US = 0x52
RANGE_IN_TX = 0x53
RANGE_CM_TX = 0x54
RANGE_US_TX = 0x55
FAKE_IN = 0x56
FAKE_CM = 0x57
FAKE_US = 0x58
BURST = 0x5C
GET_VERSION = 0x5D
GET_RANGE = 0x5E
CHANGE_ADDRESS = (0xA0, 0xAA, 0xA5)

RANGING_TIME_S = 0.065        # the sensor is busy this long after a ranging command
READ_AFTER_S = 0.070          # the host waits this long before get-range (datasheet 65-70 ms)
MIN_RANGE_M = 0.16       # the sensor reports about 16 cm for anything closer
MAX_RANGE_M = 6.0

US_PER_CM = 58.0
US_PER_IN = 148.0

COMMAND_NAMES = {
    RANGE_IN: "range_in", RANGE_CM: "range_cm", RANGE_US: "range_us",
    RANGE_IN_TX: "range_in_tx", RANGE_CM_TX: "range_cm_tx", RANGE_US_TX: "range_us_tx",
    FAKE_IN: "fake_in", FAKE_CM: "fake_cm", FAKE_US: "fake_us", BURST: "burst",
    GET_VERSION: "get_version", GET_RANGE: "get_range",
}


@dataclass(frozen=True)
class Unit:
    """A result unit: the command that ranges in it and how to turn counts into metres."""

    name: str          # 'in', 'cm', 'us'
    command: int       # ranging command, result read with GET_RANGE
    auto_command: int  # ranging command that transmits the result itself
    unit_m: float      # metres per count (0 for 'us': a time, converted with c(T))
    assumed_c: float | None
    max_counts: int    # the largest count an echo inside the 65 ms ranging window gives

    def counts_for_range(self, distance_m: float, actual_c: float) -> int:
        """Counts the sensor reports for a reflector at ``distance_m`` (device side)."""
        round_trip_us = 2.0 * distance_m / actual_c * 1e6
        if self.name == "us":
            return round(round_trip_us)
        per = US_PER_CM if self.name == "cm" else US_PER_IN
        return round(round_trip_us / per)


WINDOW_US = int(RANGING_TIME_S * 1e6)
UNITS: dict[str, Unit] = {
    "in": Unit("in", RANGE_IN, RANGE_IN_TX, INCH, assumed_speed(US_PER_IN, INCH),
               int(WINDOW_US / US_PER_IN)),
    "cm": Unit("cm", RANGE_CM, RANGE_CM_TX, 0.01, assumed_speed(US_PER_CM, 0.01),
               int(WINDOW_US / US_PER_CM)),
    "us": Unit("us", RANGE_US, RANGE_US_TX, 0.0, None, WINDOW_US),
}
UNIT_BY_COMMAND = {u.command: u for u in UNITS.values()} | {
    u.auto_command: u for u in UNITS.values()}


def encode_command(address: int, command: int) -> bytes:
    """The two bytes that send ``command`` to the sensor at ``address``."""
    if not 0 <= address <= MAX_ADDRESS:
        raise ValueError(f"SRF02 address must be 0..{MAX_ADDRESS}, got {address}")
    if not 0 <= command <= 0xFF:
        raise ValueError(f"command must be one byte, got {command}")
    return bytes((address, command))


def encode_range(counts: int) -> bytes:
    """A 2-byte range reply, high byte first (device side)."""
    return max(0, min(counts, 0xFFFF)).to_bytes(2, "big")


def decode_range(reply: bytes) -> int:
    """Counts from a 2-byte range reply; ValueError when it is not two bytes."""
    if len(reply) != 2:
        raise ValueError(f"range reply must be 2 bytes, got {len(reply)}")
    return int.from_bytes(reply, "big")


@dataclass(frozen=True)
class Command:
    """One command as the device parses it."""

    address: int
    command: int


@dataclass
class CommandParser:
    """Device side: bytes from the host in, commands out.

    An address byte is 0..15; a command byte is 0x50 or above. A byte that cannot start a
    command (above 15 where an address is expected) is counted as junk and skipped, so the
    parser resynchronises after a lost byte instead of reading every later pair shifted.
    """

    junk_bytes: int = 0
    _address: int | None = field(default=None)

    def feed(self, data: bytes) -> list[Command]:
        commands: list[Command] = []
        for byte in data:
            if self._address is None:
                if byte <= MAX_ADDRESS:
                    self._address = byte
                else:
                    self.junk_bytes += 1
            elif byte >= 0x50:
                commands.append(Command(self._address, byte))
                self._address = None
            elif byte <= MAX_ADDRESS:
                self.junk_bytes += 1          # two addresses in a row: keep the newer
                self._address = byte
            else:
                self.junk_bytes += 2
                self._address = None
        return commands
