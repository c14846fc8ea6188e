"""Exception tree of the acquisition layer.

    AcquisitionError
    ├── ConfigError      the config file is unreadable or invalid (exit status 2)
    └── BusError         the Zenoh session could not be opened or used
"""

from __future__ import annotations

import re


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


# Zenoh's errors end with where in its Rust source they were raised, some nested:
# "... (os error 98) at /root/.cargo/git/checkouts/zenoh-.../tcp.rs:61.] at .../unicast.rs:338."
_RUST_SOURCE = re.compile(r"\s+at\s+[^\s()\[\]]+\.rs:\d+(?::\d+)?\.?"
                          r"|\s*\([^\s()]+\.rs:\d+(?::\d+)?\)")


def zenoh_error_text(exc: BaseException | str) -> str:
    """A Zenoh error's message for a person: without the Rust source paths it carries."""
    return _RUST_SOURCE.sub("", str(exc)).strip()
