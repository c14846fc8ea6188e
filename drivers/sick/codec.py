"""SICK LMS2xx/PLS telegram framing: codec with no I/O (sick-lms2xx.md sections 2-4).

    offset  field
    0       STX 0x02 (no ETX)
    1       ADR   host -> scanner: the scanner's address (0x00); scanner -> host: 0x80 | address
    2-3     LEN   u16 little-endian: CMD + DATA (+ STATUS in replies)
    4       CMD   reply code = request + 0x80 (exceptions: reset 10 -> 91, then 90; 92 refusal)
    5...    DATA  little-endian words
    -1      STATUS (replies only): the last counted byte
    +2      CRC   SICK CRC-16 over STX..last counted byte, low byte first

Before a reply the scanner sends one ACK (0x06) or NAK (0x15) byte. STX, ACK and NAK values
also occur inside payloads, so frames are found by LEN and CRC only. The :class:`Framer`
resynchronises: on an impossible header or a bad CRC it drops the candidate STX and rescans
from the next byte, so garbage, a truncated telegram or a corrupted CRC never costs the
telegram behind it. ``role`` says which side's telegrams it reads.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from drivers.sick.crc import crc16, crc_bytes

STX = 0x02
ACK = 0x06
NAK = 0x15
REPLY_BIT = 0x80
MAX_LEN = 812        # 401 values + index bytes is the largest ordinary telegram (814 on the wire)


class Role(enum.Enum):
    HOST = "host"        # reads the scanner's replies (ADR has bit 7, LEN counts a status)
    DEVICE = "device"    # reads the host's requests (ADR below 0x80, no status)


@dataclass(frozen=True)
class Telegram:
    """One telegram. ``status`` is the reply's status byte (None in requests)."""

    address: int
    command: int
    data: bytes = b""
    status: int | None = None


@dataclass(frozen=True)
class AckByte:
    """The single ACK (``ok``) or NAK byte the scanner sends before a reply."""

    ok: bool


Event = Telegram | AckByte


def encode(telegram: Telegram) -> bytes:
    """Wire bytes of ``telegram``, CRC included."""
    body = bytes((telegram.command,)) + telegram.data
    if telegram.status is not None:
        body += bytes((telegram.status,))
    if len(body) > MAX_LEN:
        raise ValueError(f"telegram too long: {len(body)} > {MAX_LEN}")
    frame = bytes((STX, telegram.address)) + len(body).to_bytes(2, "little") + body
    return frame + crc_bytes(frame)


def request(command: int, data: bytes = b"", address: int = 0) -> bytes:
    """A host request to the scanner at ``address``."""
    return encode(Telegram(address, command, data))


def reply(command: int, data: bytes = b"", status: int = 0x10, address: int = 0) -> bytes:
    """A scanner reply (device side): from 0x80 | address, with a status byte."""
    return encode(Telegram(REPLY_BIT | address, command, data, status))


@dataclass
class FramerStats:
    frames: int = 0
    bad_crc: int = 0
    bad_header: int = 0     # impossible LEN or address after an STX
    truncated: int = 0      # a frame cut short by silence (see Framer.flush)
    junk_bytes: int = 0     # bytes between frames that are not ACK/NAK
    acks: int = 0
    naks: int = 0


@dataclass
class Framer:
    """Bytes in, telegrams and ACK/NAK bytes out. ``feed`` never raises."""

    role: Role = Role.HOST
    stats: FramerStats = field(default_factory=FramerStats)
    _buffer: bytearray = field(default_factory=bytearray)
    _dead: int = 0        # bytes still inside a rejected candidate: junk, not ACK/NAK/frames
    _fed: int = 0         # bytes fed so far (stream position of the buffer's end)
    ends: list[int] = field(default_factory=list)  # per telegram of the last feed: bytes
                                                   # that followed its CRC in that feed

    @property
    def pending(self) -> int:
        """Bytes buffered in an incomplete candidate frame."""
        return len(self._buffer)

    def bytes_needed(self) -> int:
        """The fewest bytes that could complete the frame being assembled (>= 1)."""
        buf = self._buffer
        if not buf or buf[0] != STX:
            return 6 if self.role is Role.DEVICE else 7
        if len(buf) < 4:
            return 4 - len(buf) + 3
        total = 4 + int.from_bytes(buf[2:4], "little") + 2
        return max(1, total - len(buf))

    def feed(self, data: bytes) -> list[Event]:
        """Events completed by ``data``. Afterwards ``ends[i]`` is the number of bytes of
        ``data`` that followed the i-th telegram's last byte (for receive stamps)."""
        self._buffer += data
        self._fed += len(data)
        self.ends = []
        return self._drain()

    def flush(self) -> list[Event]:
        """After a silence: the candidate at the front can never complete. Count it as
        truncated, and rescan what follows it (which may hold whole telegrams)."""
        events: list[Event] = []
        self.ends = []
        if self._buffer and self._buffer[0] == STX:
            self.stats.truncated += 1
            self._reject()
        while self._buffer:
            events += self._drain()
            if self._buffer:
                self.stats.junk_bytes += 1
                self._skip(1)
        return events

    def reset(self) -> None:
        """Forget everything buffered (after a reconnect or a baud change)."""
        if self._buffer:
            self.stats.junk_bytes += len(self._buffer)
        self._buffer.clear()
        self._dead = 0

    def _skip(self, n: int) -> None:
        del self._buffer[:n]
        self._dead = max(0, self._dead - n)

    def _reject(self) -> None:
        """Drop a candidate STX that turned out not to start a good frame. Its would-be
        extent is a dead window: bytes in it are junk (a 0x06 there is no ACK), and failed
        candidates in it are not counted again; good frames in it are still found."""
        buf = self._buffer
        extent = 4 + int.from_bytes(buf[2:4], "little") + 2 if len(buf) >= 4 else len(buf)
        self._dead = max(self._dead - 1, min(extent, MAX_LEN + 6) - 1)
        del buf[0]

    def _address_ok(self, address: int) -> bool:
        return bool(address & REPLY_BIT) if self.role is Role.HOST else address < REPLY_BIT

    def _drain(self) -> list[Event]:
        events: list[Event] = []
        buf = self._buffer
        minimum = 2 if self.role is Role.HOST else 1   # CMD (+ STATUS)
        while buf:
            if buf[0] != STX:
                start = buf.find(STX)
                skipped = buf[: len(buf) if start < 0 else start]
                if self._dead:
                    dead = min(self._dead, len(skipped))
                    self.stats.junk_bytes += dead
                    self._skip(dead)
                    continue
                if self.role is Role.HOST:
                    for byte in skipped:
                        if byte == ACK:
                            self.stats.acks += 1
                            events.append(AckByte(True))
                        elif byte == NAK:
                            self.stats.naks += 1
                            events.append(AckByte(False))
                        else:
                            self.stats.junk_bytes += 1
                else:
                    self.stats.junk_bytes += len(skipped)
                self._skip(len(skipped))
                continue
            if len(buf) < 4:
                break
            length = int.from_bytes(buf[2:4], "little")
            if not self._address_ok(buf[1]) or not minimum <= length <= MAX_LEN:
                if self._dead:
                    self.stats.junk_bytes += 1
                    self._skip(1)
                else:
                    self.stats.bad_header += 1
                    self._reject()
                continue
            total = 4 + length + 2
            if len(buf) < total:
                break
            if crc16(buf[: 4 + length]) != int.from_bytes(buf[4 + length: total], "little"):
                if self._dead:
                    self.stats.junk_bytes += 1
                    self._skip(1)
                else:
                    self.stats.bad_crc += 1
                    self._reject()
                continue
            body = bytes(buf[4: 4 + length])
            if self.role is Role.HOST:
                events.append(Telegram(buf[1], body[0], body[1:-1], body[-1]))
            else:
                events.append(Telegram(buf[1], body[0], body[1:]))
            self.stats.frames += 1
            self._skip(total)
            self._dead = 0
            self.ends.append(len(buf))   # bytes already buffered behind this telegram
        return events
