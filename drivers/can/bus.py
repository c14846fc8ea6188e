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
from dataclasses import dataclass
from typing import Any

import can
from can.interfaces.slcan import slcanBus

from drivers.errors import DeviceNotFound, TransportError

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
    (commands, parsing, bit rates) is python-can's. Ports without a file descriptor (pyserial
    URLs) use python-can's own reader.
    """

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
