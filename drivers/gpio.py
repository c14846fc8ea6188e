"""A digital output line (e.g. a PSD's pulsed emitter) through a sysfs GPIO ``value`` file.

``/sys/class/gpio/gpioN/value`` takes ``"1"``/``"0"`` once the line is exported and set to
output; the path is a parameter so a twin can serve a file of its own. Decision: sysfs GPIO is
deprecated in favour of the GPIO character device (libgpiod), but it needs no native library
and any line exported at boot (a udev rule or a device-tree ``gpio-hog``) works with it; a
character-device backend can sit behind the same two methods.
"""

from __future__ import annotations

import errno
import os

from drivers.errors import DeviceNotFound, TransportError


class GpioLine:
    """One output line; ``set`` writes the level and returns when the write is done."""

    def __init__(self, value_path: str, active_low: bool = False) -> None:
        self.value_path = value_path
        self.active_low = active_low
        self.level: bool | None = None   # last level set (True: active)
        self._fd: int | None = None
        self._text = (b"1\n", b"0\n") if active_low else (b"0\n", b"1\n")  # [inactive, active]

    def open(self) -> None:
        try:
            self._fd = os.open(self.value_path, os.O_WRONLY)
        except FileNotFoundError as exc:
            raise DeviceNotFound(f"GPIO line {self.value_path} does not exist "
                                 "(not exported?)") from exc
        except PermissionError as exc:
            raise TransportError(f"GPIO line {self.value_path}: permission denied "
                                 "(join the gpio group)") from exc

    def set(self, on: bool) -> None:
        if self._fd is None:
            raise TransportError(f"GPIO line {self.value_path} is not open")
        self.level = on
        try:
            os.pwrite(self._fd, self._text[on], 0)
        except OSError as exc:
            if exc.errno in (errno.ENODEV, errno.ENOENT):
                raise DeviceNotFound(f"GPIO line {self.value_path} went away") from exc
            raise TransportError(f"GPIO line {self.value_path}: {exc.strerror}") from exc

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
