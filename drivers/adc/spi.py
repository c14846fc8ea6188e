"""The SPI seam: the spidev names our drivers use, and how a device spec opens one.

A device spec is ``"B.C"`` (bus B, chip select C) or ``"/dev/spidevB.C"``, both opened with
``spidev.SpiDev`` (a C extension, an optional dependency), or a URL ``scheme://name`` served
by a handler registered with :func:`register_spi_handler`. The twins register ``sim-spi``
when :mod:`sims.mcp3008_twin` is imported; drivers never import ``sims``.

One ``xfer2`` call is one transaction: chip select falls before the first clock and rises
after the last, the MOSI bytes go out MSB first and as many MISO bytes come back.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Protocol

from drivers.adc.urls import UrlHandlers
from drivers.errors import DeviceNotFound, TransportError

SPEC_RE = re.compile(r"^(?:/dev/spidev)?(\d+)\.(\d+)$")


class SpiDevice(Protocol):
    """The subset of ``spidev.SpiDev`` our drivers use (same names)."""

    max_speed_hz: int
    mode: int
    bits_per_word: int

    def open(self, bus: int, device: int) -> None: ...

    def xfer2(self, data: list[int]) -> list[int]: ...

    def close(self) -> None: ...


SpiHandler = Callable[[str], SpiDevice]
"""Returns an *opened* device for the part of a URL after ``scheme://``."""

_handlers: UrlHandlers[SpiDevice] = UrlHandlers("SPI device")


def register_spi_handler(scheme: str, factory: SpiHandler) -> None:
    """Serve ``scheme://name`` specs with ``factory(name)`` (replaces an earlier handler)."""
    _handlers.register(scheme, factory)


def unregister_spi_handler(scheme: str) -> None:
    _handlers.unregister(scheme)


def device_label(spec: str) -> str:
    """How diagnostics name a device: ``"0.0"`` -> ``"/dev/spidev0.0"``, URLs as given."""
    match = SPEC_RE.match(spec)
    return f"/dev/spidev{match.group(1)}.{match.group(2)}" if match else spec


def open_spi_device(spec: str, speed_hz: int, mode: int = 0) -> SpiDevice:
    """Open ``spec`` and set the clock, the SPI mode (0..3) and 8-bit words."""
    if not 0 <= mode <= 3:
        raise ValueError(f"SPI mode must be 0..3, got {mode}")
    if speed_hz <= 0:
        raise ValueError(f"SPI clock must be positive, got {speed_hz} Hz")
    device = _handlers.open(spec) if "://" in spec else _open_spidev(spec)
    try:
        device.max_speed_hz = speed_hz
        device.mode = mode
        device.bits_per_word = 8
    except OSError as exc:
        device.close()
        raise TransportError(f"cannot configure {device_label(spec)}: {exc}") from exc
    return device


def _open_spidev(spec: str) -> SpiDevice:
    match = SPEC_RE.match(spec)
    if match is None:
        raise DeviceNotFound(
            f"{spec!r} is not an SPI device: give 'B.C' ('0.0'), a path ('/dev/spidev0.0') "
            "or a registered URL (e.g. 'sim-spi://name')")
    bus, chip_select = int(match.group(1)), int(match.group(2))
    path = device_label(spec)
    try:
        import spidev
    except ImportError as exc:
        raise TransportError(
            f"cannot open {path}: the spidev module is not installed (pip install spidev; a C "
            "extension, it needs a compiler and the Linux headers)") from exc
    device = spidev.SpiDev()
    try:
        device.open(bus, chip_select)
    except FileNotFoundError as exc:
        raise DeviceNotFound(
            f"{path} does not exist (SPI not enabled? on a Raspberry Pi: dtparam=spi=on; or "
            "a kernel driver such as mcp320x owns the chip select)") from exc
    except PermissionError as exc:
        raise TransportError(
            f"permission denied opening {path}: add the daemon's user to the 'spi' group") from exc
    except OSError as exc:
        raise TransportError(f"cannot open {path}: {exc}") from exc
    return device
