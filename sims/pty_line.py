"""A serial line served from the device side over a pseudo-terminal.

The twin holds the pty master; a driver opens the slave like any tty. Because pty slave
names (``/dev/pts/N``) change whenever a pty is recreated, the line also keeps a stable
symlink (``link_path``) the way udev keeps ``/dev/serial/by-id/...``: unplugging closes the
pty and removes the link (the driver's next read fails with EIO and its reopen finds no
device); replugging creates a new pty and points the link at it.

The twin keeps its own slave descriptor open so that reads on the master do not fail while
no driver has the port open, and so that it can read the line settings the driver chose
(termios speed; parity is not visible through a pty). Writes to the master are non-blocking:
bytes a full buffer cannot take are dropped and counted, as a UART would lose them.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import termios
import threading
import time
import tty

BAUD_CONSTANTS = {getattr(termios, f"B{b}"): b for b in (
    1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600)
    if hasattr(termios, f"B{b}")}


class PtyLine:
    """Device end of a serial line on a pseudo-terminal, with plug and unplug."""

    def __init__(self, link_path: str) -> None:
        if os.path.lexists(link_path) and not self._is_pty_link(link_path):
            raise FileExistsError(f"{link_path} exists and is not a twin's pty link: "
                                  "refusing to replace it")
        self.link_path = link_path
        self.dropped_bytes = 0
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self.plug()

    @staticmethod
    def _is_pty_link(path: str) -> bool:
        """A symlink into /dev/pts (left by a twin that did not shut down)."""
        return os.path.islink(path) and os.readlink(path).startswith("/dev/pts/")

    @property
    def plugged(self) -> bool:
        return self._master is not None

    @property
    def slave_name(self) -> str | None:
        return os.ttyname(self._slave) if self._slave is not None else None

    def plug(self) -> None:
        """Create the pty and point ``link_path`` at its slave."""
        with self._lock:
            if self._master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)  # no echo, no line discipline until the driver sets its own
            os.set_blocking(master, False)
            self._master, self._slave = master, slave
            tmp = f"{self.link_path}.{os.getpid()}.tmp"
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            os.symlink(os.ttyname(slave), tmp)
            os.replace(tmp, self.link_path)

    def unplug(self) -> None:
        """Close the pty (the driver sees EIO/hang-up) and remove the link."""
        with self._lock:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link_path)
            for fd in (self._master, self._slave):
                if fd is not None:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._master = self._slave = None

    close = unplug

    # The descriptors are only used under the lock, so an unplug from another thread can never
    # close one that is in use (and let its number be reused by another device's pty).

    def client_baud(self) -> int | None:
        """The line speed the driver set on its end, or None when unplugged or unknown."""
        with self._lock:
            if self._slave is None:
                return None
            try:
                attrs = termios.tcgetattr(self._slave)
            except (termios.error, OSError):
                return None
        return BAUD_CONSTANTS.get(attrs[5])

    def write(self, data: bytes) -> int:
        """Send bytes toward the driver now; returns how many the line took."""
        with self._lock:
            if self._master is None:
                return 0
            try:
                written = os.write(self._master, data)
            except BlockingIOError:
                written = 0
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    return 0
                raise
        self.dropped_bytes += len(data) - written
        return written

    def read(self, timeout_s: float) -> bytes:
        """Bytes the driver sent, waiting up to ``timeout_s``; b'' on timeout or unplugged."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            # wait in short slices so that plug and unplug never wait long for the lock
            step = min(0.01, max(0.0, deadline - time.monotonic()))
            with self._lock:
                master = self._master
                if master is not None:
                    try:
                        ready, _, _ = select.select([master], [], [], step)
                        if ready:
                            return os.read(master, 4096)
                    except (BlockingIOError, InterruptedError):
                        pass
                    except (OSError, ValueError):
                        return b""
            if master is None and step > 0:
                time.sleep(step)
            if time.monotonic() >= deadline:
                return b""
