"""Exception tree of the acquisition layer.

    AcquisitionError
    ├── ConfigError      the config file is unreadable or invalid (exit status 2)
    └── BusError         the Zenoh session could not be opened or used
"""

from __future__ import annotations


class AcquisitionError(Exception):
    """Root of the acquisition layer's errors."""


class ConfigError(AcquisitionError):
    """A config problem, naming the file, the device and the key."""

    def __init__(self, path: str, message: str, device: str | None = None,
                 key: str | None = None) -> None:
        self.path = path
        self.device = device
        self.key = key
        where = [path]
        if device is not None:
            where.append(f"device {device!r}")
        if key is not None:
            where.append(f"key {key!r}")
        super().__init__(f"{': '.join(where)}: {message}")


class BusError(AcquisitionError):
    """The Zenoh bus failed."""
