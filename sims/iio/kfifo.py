"""The IIO twin's ``/dev/iio:deviceN``: a named FIFO standing in for the buffer's character
device, sized and filled like the kernel's kfifo.

The twin holds the FIFO open O_RDWR, so a reader sees no EOF while the device exists; closing
it (a removal) gives a reader EOF once drained. The kfifo holds roundup_pow_of_two(``length``)
scans; a scan that does not fit is dropped (``iio_store_to_kfifo``), and the pipe is made big
enough for the whole kfifo (its default is 64 KiB). Enabling the buffer resets the kfifo;
the twin also empties the FIFO when it sees the buffer disabled (on a kernel what is left
stays readable until the next enable).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import struct
import termios

CHAR_DEVICE_MODE = 0o660


def kfifo_capacity(length: int) -> int:
    """Scans a kfifo of ``length`` holds: roundup_pow_of_two."""
    return 1 << (length - 1).bit_length()


class CharDevice:
    """The FIFO at ``path``, made and held open by :meth:`create`, gone after :meth:`remove`."""

    def __init__(self, path: str, fd: int) -> None:
        self.path = path
        self.fd = fd

    @classmethod
    def create(cls, path: str) -> CharDevice:
        os.mkfifo(path, CHAR_DEVICE_MODE)
        return cls(path, os.open(path, os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC))

    def remove(self) -> None:
        """Close our end (a reader then sees EOF) and delete the FIFO."""
        os.close(self.fd)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def queued_bytes(self) -> int:
        raw = fcntl.ioctl(self.fd, termios.FIONREAD, b"\0\0\0\0")
        return struct.unpack("i", raw)[0]

    def size_pipe(self, nbytes: int) -> None:
        """Make the pipe hold ``nbytes`` (the whole kfifo)."""
        with contextlib.suppress(OSError, AttributeError):   # above pipe-max-size: keep it
            if fcntl.fcntl(self.fd, fcntl.F_GETPIPE_SZ) < nbytes:
                fcntl.fcntl(self.fd, fcntl.F_SETPIPE_SZ, nbytes)

    def drain(self) -> None:
        """Discard everything queued."""
        with contextlib.suppress(BlockingIOError):
            while os.read(self.fd, 65536):
                pass

    def push_many(self, scans: list[bytes], limit_bytes: int) -> int:
        """Queue as many of ``scans`` (oldest first) as the kfifo (``limit_bytes``) has room
        for, in one write, so a reader woken by the first finds them all; how many went in
        (the rest are dropped, as iio_store_to_kfifo drops a scan that does not fit)."""
        room = limit_bytes - self.queued_bytes()
        fit = 0
        for scan in scans:
            if len(scan) > room:
                break
            room -= len(scan)
            fit += 1
        if not fit:
            return 0
        try:
            os.write(self.fd, b"".join(scans[:fit]))
        except BlockingIOError:
            return 0
        return fit
