"""The CAN transport: a python-can ``Bus`` with our errors.

``interface = "socketcan"`` (``channel = "can0"``) on a robot; ``"slcan"`` for a USB-CAN
adapter speaking Lawicel on a serial port (``channel`` = the port, ``bitrate`` set by the
adapter's ``Sn`` command); ``"virtual"`` for in-process tests. An absent port or interface is
:class:`~drivers.errors.DeviceNotFound` (retried with back-off), any other failure to open
:class:`~drivers.errors.TransportError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import can

from drivers.errors import DeviceNotFound, TransportError

BITRATES = (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)


@dataclass(frozen=True)
class CanSettings:
    interface: str
    channel: str
    bitrate: int = 500_000
    # slcan: python-can waits this long after opening the port (real adapters reset on open)
    sleep_after_open_s: float = 0.0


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
        return can.Bus(interface=settings.interface, channel=settings.channel, **extra)
    except (can.CanError, OSError, ValueError) as exc:
        raise TransportError(f"{settings.interface} {settings.channel}: {exc}") from exc
