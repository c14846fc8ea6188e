"""The CAN transport: a python-can ``Bus`` with our errors.

``interface = "socketcan"`` (``channel = "can0"``) on a robot; ``"slcan"`` for a USB-CAN
adapter speaking Lawicel on a serial port (``channel`` = the port, ``bitrate`` set by the
adapter's ``Sn`` command); ``"virtual"`` for in-process tests. An absent port or interface is
:class:`~drivers.errors.DeviceNotFound` (retried with back-off), any other failure to open
:class:`~drivers.errors.TransportError`.
"""

from __future__ import annotations

import io
import os
import select
import time
from binascii import unhexlify
from dataclasses import dataclass
from typing import Any

import can
from can.interfaces.slcan import slcanBus
from can.util import CAN_FD_DLC

from drivers.errors import DeviceNotFound, TransportError

# a data frame as BufferedSlcanBus.recv_data_frames gives it: (id, extended id, data)
Frame = tuple[int, bool, bytes]

BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)


@dataclass(frozen=True)
class CanSettings:
    interface: str
    channel: str
    bitrate: int = 500_000
    # slcan: python-can waits this long after opening the port (real adapters reset on open)
    sleep_after_open_s: float = 0.0


class BufferedSlcanBus(slcanBus):
    """python-can's slcan interface, reading what the port holds in one system call.

    python-can 4.6 reads the port one byte per call (a select and a read per byte, about
    125 us of CPU for a 25-byte frame line) and polls every millisecond while waiting; this
    waits in ``select`` for the whole timeout and splits lines from a buffer. Everything else
    (commands, bit rates) is python-can's, and so is the parsing of :meth:`recv`. Ports
    without a file descriptor (pyserial URLs) use python-can's own reader.

    :meth:`recv_data_frames` is the fast path for a session that reads a stream of data
    frames: one wait, one read, every complete line the port holds parsed at once into
    ``(id, extended, data)`` tuples, with no python-can ``Message`` per frame. Its
    construction, the software filters and a ``select`` per frame were most of what reading
    two 1 kHz encoders cost (the raw-frame session alone: 10 % of a core before, 5-6 % with
    this path, of which the wake-up, ``poll`` and ``read`` are about 2.5 %).
    """

    bad_lines = 0   # frame lines that did not parse (garbage on the line), skipped
    _poller: Any = None   # select.poll on the port, once (False: the port has no fd)
    _fd = -1

    def _take_line(self) -> str | None:
        buffer = self._buffer
        ends = [i for i in (buffer.find(self._OK), buffer.find(self._ERROR)) if i >= 0]
        if not ends:
            return None
        end = min(ends) + 1
        line = bytes(buffer[:end]).decode(errors="replace")
        del buffer[:end]
        return line

    def _read(self, timeout: float | None) -> str | None:
        port = self.serialPortOrig
        try:
            fd = port.fileno()
        except (AttributeError, io.UnsupportedOperation, ValueError):
            return super()._read(timeout)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            line = self._take_line()
            if line is not None:
                return line
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                ready, _, _ = select.select([fd], [], [], remaining)
                if not ready:
                    return None
                data = os.read(fd, 4096)
            except OSError as exc:
                raise can.CanOperationError(f"could not read from the adapter: {exc}") from exc
            if not data:
                raise can.CanOperationError("the adapter went away (end of file)")
            self._buffer.extend(data)

    def _port_poller(self) -> Any:
        try:
            fd = self.serialPortOrig.fileno()
        except (AttributeError, io.UnsupportedOperation, ValueError):
            self._poller = False
            return False
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        self._poller, self._fd = poller, fd
        return poller

    def recv_data_frames(self, timeout: float | None) -> list[Frame]:
        """The data frames (classic and FD) the port holds, as ``(id, extended, data)``;
        waits up to ``timeout`` for the first one (an empty list when none came).

        Remote frames and the adapter's replies (``z``, BELL, ...) are skipped, and
        python-can's ``can_filters`` are not applied here: the caller picks its ids. The common
        case (standard and extended data frames) is parsed here, in one function: at 1 000
        wake-ups a second, with the caches cold after each sleep, every step counts.
        """
        poller = self._poller
        if poller is None:
            poller = self._port_poller()
        if poller is False:
            return self._recv_data_frames_slow(timeout)
        frames: list[Frame] = []
        buffer = self._buffer
        if self._queue.qsize():   # lines python-can's command helpers read past come first
            queued = []
            while self._queue.qsize():
                queued.append(self._queue.get_nowait())
            buffer[:0] = "".join(queued).encode("ascii", "replace")
        wait_ms = None if timeout is None else timeout * 1000.0
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if buffer and (13 in buffer or 7 in buffer):
                data = bytes(buffer)   # whole lines python-can's reader left
                buffer.clear()
            else:
                try:
                    if not poller.poll(wait_ms):
                        return frames
                    data = os.read(self._fd, 4096)
                except OSError as exc:
                    raise can.CanOperationError(
                        f"could not read from the adapter: {exc}") from exc
                if not data:
                    raise can.CanOperationError("the adapter went away (end of file)")
                if buffer:   # the start of a line the last read ended in
                    data = bytes(buffer) + data
                    buffer.clear()
            if 7 in data:   # BELL: a refused command; it ends a line as CR does
                data = data.replace(b"\a", b"\r")
            lines = data.split(b"\r")
            tail = lines.pop()
            if tail:
                buffer += tail   # completed by the next read
            append = frames.append
            for line in lines:
                kind = line[:1]
                try:
                    if kind == b"t":
                        dlc = line[4] - 48   # the DLC digit, as int() reads it
                        if not 0 <= dlc <= 9:
                            raise ValueError(line)
                        append((int(line[1:4], 16), False, unhexlify(line[5:5 + 2 * dlc])))
                    elif kind == b"T":
                        dlc = line[9] - 48
                        if not 0 <= dlc <= 9:
                            raise ValueError(line)
                        append((int(line[1:9], 16), True, unhexlify(line[10:10 + 2 * dlc])))
                    elif kind and kind in b"xdDbB":   # CANdapter's x, CAN FD
                        self._parse_other(line, frames)
                except (ValueError, IndexError):   # binascii.Error is a ValueError
                    self.bad_lines += 1
            if frames:
                return frames
            if deadline is not None:
                wait_ms = max(0.0, deadline - time.monotonic()) * 1000.0

    @staticmethod
    def _parse_other(line: bytes, frames: list[Frame]) -> None:
        """CANdapter's extended ``x`` line and the CAN FD ``d``/``D``/``b``/``B`` ones, as
        python-can parses them (ValueError, IndexError: not a frame)."""
        kind = line[:1]
        if kind == b"x":
            dlc = int(line[9:10])
            frames.append((int(line[1:9], 16), True, unhexlify(line[10:10 + 2 * dlc])))
        elif kind in (b"d", b"b"):
            size = CAN_FD_DLC[int(line[4:5], 16)]
            frames.append((int(line[1:4], 16), False, unhexlify(line[5:5 + 2 * size])))
        else:
            size = CAN_FD_DLC[int(line[9:10], 16)]
            frames.append((int(line[1:9], 16), True, unhexlify(line[10:10 + 2 * size])))

    def _recv_data_frames_slow(self, timeout: float | None) -> list[Frame]:
        """python-can's reader, for ports without a file descriptor."""
        frames: list[Frame] = []
        message = self.recv(timeout)
        while message is not None:
            if not message.is_remote_frame and not message.is_error_frame:
                frames.append((message.arbitration_id, message.is_extended_id,
                               bytes(message.data)))
            message = self.recv(0.0)
        return frames


def open_bus(settings: CanSettings, **kwargs: Any) -> can.BusABC:
    """Open the bus; ``kwargs`` go to python-can (e.g. ``can_filters``)."""
    extra: dict[str, Any] = dict(kwargs)
    if settings.interface == "slcan":
        if "://" not in settings.channel and not os.path.exists(settings.channel):
            raise DeviceNotFound(f"{settings.channel}: no such adapter (not plugged in?)")
        extra["sleep_after_open"] = settings.sleep_after_open_s
        extra["bitrate"] = settings.bitrate
    elif settings.interface == "socketcan" and not os.path.exists(
            f"/sys/class/net/{settings.channel}"):
        raise DeviceNotFound(f"no CAN interface {settings.channel} (ip link?)")
    try:
        if settings.interface == "slcan":
            return BufferedSlcanBus(channel=settings.channel, **extra)
        return can.Bus(interface=settings.interface, channel=settings.channel, **extra)
    except (can.CanError, OSError, ValueError) as exc:
        raise TransportError(f"{settings.interface} {settings.channel}: {exc}") from exc
