"""Serial transport over pyserial's ``serial_for_url``.

A port is a path (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``, a pseudo-terminal or a symlink
to one) or any pyserial URL (``socket://host:port``, ``spy:///dev/ttyUSB0``, ``loop://``).
Paths are resolved on every open, so a udev symlink that moves to a new node after a replug is
followed. pyserial exceptions are translated to :mod:`drivers.errors` with advice.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import select
import termios
import time
from dataclasses import dataclass

import serial

from drivers.errors import DeviceNotFound, TransportError

PARITIES = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD}

_ADVICE = {
    errno.EACCES: "permission denied: add the daemon's user to the 'dialout' group",
    errno.EBUSY: "port busy: another process (or ModemManager) holds it",
    errno.ENODEV: "device gone (unplugged?)",
    errno.ENOENT: "no such device (not plugged in?)",
    errno.EIO: "I/O error (unplugged?)",
}


@dataclass(frozen=True)
class SerialSettings:
    """Line settings: baud, data bits, parity (N/E/O), stop bits."""

    baudrate: int = 9600
    bytesize: int = 8
    parity: str = "N"
    stopbits: int = 1

    @property
    def bits_per_byte(self) -> int:
        """Bits on the wire per byte: start + data + parity + stop."""
        return 1 + self.bytesize + (0 if self.parity == "N" else 1) + self.stopbits

    @property
    def byte_time_s(self) -> float:
        """Seconds one byte occupies the line."""
        return self.bits_per_byte / self.baudrate


def _describe(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    advice = _ADVICE.get(code) if code is not None else None
    return f"{exc} ({advice})" if advice else str(exc)


class SerialPort:
    """A serial port that reads with a timeout and stamps the arrival of what it read.

    ``read_some`` returns ``(data, receive_mono_ns)``: the monotonic time at which ``read``
    returned, which bounds the arrival of the last byte from above (serial has no kernel stamp).
    """

    def __init__(self, url: str, settings: SerialSettings, read_timeout_s: float = 0.1) -> None:
        self.url = url
        self.settings = settings
        self.read_timeout_s = read_timeout_s
        self._port: serial.SerialBase | None = None
        self._wake_threshold = 1

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def open(self) -> None:
        """Open (or reopen) the port; raises DeviceNotFound or TransportError."""
        self.close()
        url = self.url
        if "://" not in url:
            if not os.path.exists(url):
                raise DeviceNotFound(f"{url}: no such device (not plugged in?)")
            url = os.path.realpath(url)
        try:
            port = serial.serial_for_url(
                url,
                baudrate=self.settings.baudrate,
                bytesize=self.settings.bytesize,
                parity=PARITIES[self.settings.parity],
                stopbits=self.settings.stopbits,
                timeout=self.read_timeout_s,
                exclusive=True if "://" not in url else None,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            if getattr(exc, "errno", None) == errno.ENOENT:
                raise DeviceNotFound(f"{self.url}: {_describe(exc)}") from exc
            raise TransportError(f"{self.url}: {_describe(exc)}") from exc
        self._port = port
        self._wake_threshold = 1

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    def set_baudrate(self, baudrate: int) -> None:
        """Change the host's line speed (after the device acknowledged a baud change)."""
        port = self._require()
        if baudrate == port.baudrate:
            return   # (re-applying termios on a pty with parity fails with EINVAL)
        try:
            port.baudrate = baudrate
        except (serial.SerialException, OSError, ValueError, termios.error) as exc:
            raise TransportError(f"{self.url}: cannot set {baudrate} baud: {exc}") from exc
        self.settings = dataclasses.replace(self.settings, baudrate=baudrate)
        self._wake_threshold = 1   # pyserial rewrote termios

    def set_wake_threshold(self, n_bytes: int) -> bool:
        """Wake readers only once ``n_bytes`` are buffered (termios VMIN with VTIME 0).

        The kernel's tty layer then reports the port readable when a whole frame has
        arrived instead of once per byte, so a 5-byte frame costs one wake-up, not five;
        reads still return at the read timeout with whatever arrived. Returns False when
        the port is not a local tty (URL transports), which then wake per byte.
        """
        port = self._require()
        fd = getattr(port, "fd", None)
        if fd is None:
            return False
        vmin = max(1, min(n_bytes, 255))      # VMIN is one byte (cc_t)
        if vmin == self._wake_threshold:
            return True                       # a 732-byte frame: 255 until the last 255
        try:
            attrs = termios.tcgetattr(fd)
            attrs[6][termios.VMIN] = vmin
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, OSError):
            return False
        self._wake_threshold = vmin
        return True

    def read_some(self, max_bytes: int = 4096) -> tuple[bytes, int]:
        """Block up to the read timeout for data; return what is there and when it was read.

        At the timeout, bytes below the wake threshold are returned too. Local ttys are
        read directly (one select, then non-blocking reads until nothing is left) so the wake
        threshold holds; URL transports go through pyserial. With VMIN above 64 a tty's
        read() returns 64 bytes at a time (seen on Linux 7.3, ptys and the n_tty line
        discipline), so one read per wake-up would leave the rest of a 255-byte wake
        threshold for the next wake-up, and the stamp (the last byte read) would be that of
        a byte still followed by buffered ones.
        """
        port = self._require()
        fd = getattr(port, "fd", None)
        try:
            if fd is None:
                return self._read_some_pyserial(port, max_bytes)
            ready, _, _ = select.select([fd], [], [], self.read_timeout_s)
            data = self._drain(fd, max_bytes)
            if ready and not data:
                raise TransportError(f"{self.url}: readable but no data (device unplugged?)")
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.url}: {_describe(exc)}") from exc
        return data, time.monotonic_ns()

    @staticmethod
    def _drain(fd: int, max_bytes: int) -> bytes:
        """What the non-blocking ``fd`` holds, up to ``max_bytes``, read until it is empty."""
        chunks: list[bytes] = []
        left = max_bytes
        while left > 0:
            try:
                chunk = os.read(fd, left)
            except BlockingIOError:
                break
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return chunks[0] if len(chunks) == 1 else b"".join(chunks)

    @staticmethod
    def _read_some_pyserial(port: serial.SerialBase, max_bytes: int) -> tuple[bytes, int]:
        first = port.read(1)
        waiting = port.in_waiting
        rest = port.read(min(waiting, max_bytes - len(first))) if waiting else b""
        return first + rest, time.monotonic_ns()

    def read_exactly(self, n: int, timeout_s: float) -> tuple[bytes, int]:
        """Read ``n`` bytes or fewer when ``timeout_s`` passes; returns (data, last read time)."""
        deadline = time.monotonic() + timeout_s
        data = b""
        stamp = time.monotonic_ns()
        port = self._require()
        try:
            while len(data) < n:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                port.timeout = min(remaining, self.read_timeout_s)
                chunk = port.read(n - len(data))
                if chunk:
                    data += chunk
                    stamp = time.monotonic_ns()
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.url}: {_describe(exc)}") from exc
        finally:
            if self._port is not None:
                self._port.timeout = self.read_timeout_s
                self._wake_threshold = 1   # pyserial reapplies termios: VMIN is 1 again
        return data, stamp

    def discard_input(self) -> int:
        """Drop unread input; returns how many bytes were dropped."""
        port = self._require()
        try:
            waiting = port.in_waiting
            if waiting:
                port.read(waiting)
            return waiting
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.url}: {_describe(exc)}") from exc

    def write(self, data: bytes) -> None:
        port = self._require()
        try:
            port.write(data)
            port.flush()
        except (serial.SerialException, OSError) as exc:
            raise TransportError(f"{self.url}: {_describe(exc)}") from exc

    def _require(self) -> serial.SerialBase:
        if self._port is None:
            raise TransportError(f"{self.url}: port is not open")
        return self._port

    def __enter__(self) -> SerialPort:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
