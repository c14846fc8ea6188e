"""A kernel V4L2 capture device (``/dev/videoN``) as a :class:`~drivers.video.source.FrameSource`.

Thin: one method per ioctl sequence, no policy (that is the session's). linuxpy opens the node
(non-blocking) and supplies the ctypes structs and ioctl numbers; the calls linuxpy gets wrong
for analog capture are made raw (reference section 5):

- S_FMT: linuxpy always sends ``field = ANY``; a raw ``v4l2_format`` carries the asked field,
  and G_FMT reads back what the driver granted.
- S_STD / QUERYSTD take a pointer to a u64 ``v4l2_std_id``: a ``ctypes.c_uint64`` is passed.
- CROPCAP: linuxpy turns ``pixelaspect`` into a float; the raw struct keeps the fraction.
- Buffers: MMAP, mapped once at :meth:`start`; :meth:`dequeue` waits with ``select()`` and
  hands out a ``memoryview`` on the mapping (no copy), valid until :meth:`requeue`.

Errors: ENOENT / ENODEV -> :class:`~drivers.errors.DeviceNotFound`; EINVAL on S_INPUT, S_STD
or S_FMT -> :class:`~drivers.video.source.FormatRefused`; ENOLINK -> ``NoSignal``; EBUSY, EIO,
EACCES, EPERM, ENXIO -> :class:`~drivers.errors.TransportError`; anything else ->
:class:`~drivers.video.source.VideoError`. EAGAIN on DQBUF (a spurious wake-up) is no frame.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import mmap
import select
from collections.abc import Iterator
from fractions import Fraction

from linuxpy.ioctl import ioctl
from linuxpy.video import raw
from linuxpy.video.device import Device

from drivers.errors import DeviceNotFound, TransportError
from drivers.video.source import (
    CapturedBuffer,
    CaptureFormat,
    CropCapability,
    DeviceInfo,
    FormatRefused,
    FormatRequest,
    NoSignal,
    Rect,
    VideoError,
    fourcc_code,
    fourcc_name,
)

BUF_TYPE_VIDEO_CAPTURE = 1   # enum v4l2_buf_type
MEMORY_MMAP = 1              # enum v4l2_memory
CAP_STREAMING = 0x0400_0000
CAP_DEVICE_CAPS = 0x8000_0000
MAX_INPUTS = 64

_TRANSPORT = {errno.EBUSY, errno.EIO, errno.EACCES, errno.EPERM, errno.ENXIO}
_GONE = {errno.ENOENT, errno.ENODEV}


def _error(path: str, what: str, exc: OSError, refusable: bool = False) -> Exception:
    code = exc.errno
    name = errno.errorcode.get(code or 0, str(code))
    text = f"{path}: {what}: {name} {exc.strerror or ''}".rstrip()
    if code in _GONE:
        return DeviceNotFound(text)
    if refusable and code == errno.EINVAL:
        return FormatRefused(text)
    if code == errno.ENOLINK:
        return NoSignal(text)
    if code in _TRANSPORT:
        return TransportError(text)
    return VideoError(text)


def _rect(r: raw.v4l2_rect) -> Rect:
    return Rect(left=int(r.left), top=int(r.top), width=int(r.width), height=int(r.height))


class V4l2Source:
    """A FrameSource on a V4L2 capture node, e.g. ``V4l2Source("/dev/video0")``."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._device: Device | None = None
        self._maps: list[mmap.mmap] = []
        self._views: list[memoryview] = []
        self._streaming = False
        self._requested = False

    # --- plumbing -------------------------------------------------------------------------
    def _fd(self) -> int:
        if self._device is None or self._device.closed:
            raise TransportError(f"{self.path}: not open")
        return self._device.fileno()

    @contextlib.contextmanager
    def _ioctl_errors(self, what: str, refusable: bool = False) -> Iterator[None]:
        try:
            yield
        except OSError as exc:
            raise _error(self.path, what, exc, refusable) from exc

    def _call(self, what: str, request: int, arg: object, refusable: bool = False) -> None:
        fd = self._fd()
        with self._ioctl_errors(what, refusable):
            ioctl(fd, request, arg)

    # --- FrameSource ------------------------------------------------------------------------
    def open(self) -> DeviceInfo:
        """Open the node, QUERYCAP and ENUMINPUT."""
        device = Device(self.path)
        with self._ioctl_errors("open"):
            device.open()
        self._device = device
        try:
            caps = raw.v4l2_capability()
            self._call("QUERYCAP", raw.IOC.QUERYCAP, caps)
            inputs = self._inputs()
        except Exception:
            self.close()
            raise
        flags = caps.device_caps if caps.capabilities & CAP_DEVICE_CAPS else caps.capabilities
        return DeviceInfo(driver=caps.driver.decode(errors="replace"),
                          card=caps.card.decode(errors="replace"),
                          bus_info=caps.bus_info.decode(errors="replace"),
                          inputs=inputs, streaming=bool(flags & CAP_STREAMING))

    def _inputs(self) -> tuple[str, ...]:
        names: list[str] = []
        fd = self._fd()
        for index in range(MAX_INPUTS):
            inp = raw.v4l2_input()
            inp.index = index
            try:
                ioctl(fd, raw.IOC.ENUMINPUT, inp)
            except OSError as exc:
                if exc.errno in (errno.EINVAL, errno.ENOTTY):
                    break   # past the last input (ENOTTY: no inputs at all)
                raise _error(self.path, "ENUMINPUT", exc) from exc
            names.append(inp.name.decode(errors="replace"))
        return tuple(names)

    def set_input(self, index: int) -> None:
        self._call("S_INPUT", raw.IOC.S_INPUT, ctypes.c_int(index), refusable=True)

    def set_standard(self, std_id: int) -> None:
        self._call("S_STD", raw.IOC.S_STD, ctypes.c_uint64(std_id), refusable=True)

    def query_standard(self) -> int:
        """QUERYSTD: the standards the signal may be (0: no signal). A device that cannot
        detect (ENOTTY / ENODATA) is FormatRefused."""
        std = ctypes.c_uint64(0)
        fd = self._fd()
        try:
            ioctl(fd, raw.IOC.QUERYSTD, std)
        except OSError as exc:
            if exc.errno in (errno.ENOTTY, errno.ENODATA):
                raise FormatRefused(f"{self.path}: QUERYSTD unsupported") from exc
            raise _error(self.path, "QUERYSTD", exc) from exc
        return int(std.value)

    def set_format(self, request: FormatRequest) -> CaptureFormat:
        """Raw S_FMT with the asked field, then G_FMT: what the driver granted."""
        fmt = raw.v4l2_format()
        fmt.type = BUF_TYPE_VIDEO_CAPTURE
        fmt.fmt.pix.width = request.width
        fmt.fmt.pix.height = request.height
        fmt.fmt.pix.pixelformat = fourcc_code(request.fourcc)
        fmt.fmt.pix.field = request.field
        fmt.fmt.pix.bytesperline = 0
        fmt.fmt.pix.sizeimage = 0
        self._call("S_FMT", raw.IOC.S_FMT, fmt, refusable=True)
        got = raw.v4l2_format()
        got.type = BUF_TYPE_VIDEO_CAPTURE
        self._call("G_FMT", raw.IOC.G_FMT, got)
        pix = got.fmt.pix
        return CaptureFormat(width=int(pix.width), height=int(pix.height),
                             fourcc=fourcc_name(int(pix.pixelformat)), field=int(pix.field),
                             bytesperline=int(pix.bytesperline), sizeimage=int(pix.sizeimage))

    def crop_capability(self) -> CropCapability:
        crop = raw.v4l2_cropcap()
        crop.type = BUF_TYPE_VIDEO_CAPTURE
        self._call("CROPCAP", raw.IOC.CROPCAP, crop)
        num, den = int(crop.pixelaspect.numerator), int(crop.pixelaspect.denominator)
        aspect = Fraction(num, den) if num and den else Fraction(1)
        return CropCapability(bounds=_rect(crop.bounds), defrect=_rect(crop.defrect),
                              pixelaspect=aspect)

    def start(self, buffers: int) -> int:
        """REQBUFS(MMAP, n), QUERYBUF + mmap each, QBUF all, STREAMON; the count granted."""
        req = raw.v4l2_requestbuffers()
        req.type = BUF_TYPE_VIDEO_CAPTURE
        req.memory = MEMORY_MMAP
        req.count = buffers
        self._call("REQBUFS", raw.IOC.REQBUFS, req)
        count = int(req.count)
        self._requested = True
        if count == 0:
            raise TransportError(f"{self.path}: REQBUFS granted no buffers")
        try:
            fd = self._fd()
            for index in range(count):
                buf = self._buffer(index)
                self._call("QUERYBUF", raw.IOC.QUERYBUF, buf)
                with self._ioctl_errors("mmap"):
                    mapping = mmap.mmap(fd, int(buf.length), flags=mmap.MAP_SHARED,
                                        prot=mmap.PROT_READ | mmap.PROT_WRITE,
                                        offset=int(buf.m.offset))
                self._maps.append(mapping)
                self._views.append(memoryview(mapping))
            for index in range(count):
                self._call("QBUF", raw.IOC.QBUF, self._buffer(index))
            self._call("STREAMON", raw.IOC.STREAMON, ctypes.c_int(BUF_TYPE_VIDEO_CAPTURE))
        except Exception:
            self.stop()
            raise
        self._streaming = True
        return count

    @staticmethod
    def _buffer(index: int) -> raw.v4l2_buffer:
        buf = raw.v4l2_buffer()
        buf.type = BUF_TYPE_VIDEO_CAPTURE
        buf.memory = MEMORY_MMAP
        buf.index = index
        return buf

    def dequeue(self, timeout_s: float) -> CapturedBuffer | None:
        """Wait up to ``timeout_s`` for a filled buffer (DQBUF); None when none came."""
        fd = self._fd()
        ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
        if not ready:
            return None
        buf = self._buffer(0)
        try:
            ioctl(fd, raw.IOC.DQBUF, buf)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EINTR):
                return None
            raise _error(self.path, "DQBUF", exc) from exc
        index, used = int(buf.index), int(buf.bytesused)
        if not 0 <= index < len(self._views):
            raise TransportError(f"{self.path}: DQBUF returned unknown buffer {index}")
        stamp = int(buf.timestamp.secs) * 1_000_000_000 + int(buf.timestamp.usecs) * 1000
        return CapturedBuffer(index=index, data=self._views[index][:used], bytesused=used,
                              sequence=int(buf.sequence), timestamp_ns=stamp,
                              flags=int(buf.flags), field=int(buf.field))

    def requeue(self, buffer: CapturedBuffer) -> None:
        """QBUF the buffer back; its ``data`` view is released and must not be used."""
        buffer.data.release()
        if self._streaming:
            self._call("QBUF", raw.IOC.QBUF, self._buffer(buffer.index))

    def stop(self) -> None:
        """STREAMOFF, unmap, REQBUFS(0). Idempotent; errors of a vanished device ignored."""
        device_open = self._device is not None and not self._device.closed
        if self._streaming and device_open:
            with contextlib.suppress(OSError):
                ioctl(self._fd(), raw.IOC.STREAMOFF, ctypes.c_int(BUF_TYPE_VIDEO_CAPTURE))
        self._streaming = False
        for view in self._views:
            view.release()
        for mapping in self._maps:
            # a frame view still held by a caller keeps its mapping alive until it goes
            with contextlib.suppress(BufferError):
                mapping.close()
        self._views, self._maps = [], []
        if self._requested and device_open:
            req = raw.v4l2_requestbuffers()
            req.type = BUF_TYPE_VIDEO_CAPTURE
            req.memory = MEMORY_MMAP
            req.count = 0
            with contextlib.suppress(OSError):
                ioctl(self._fd(), raw.IOC.REQBUFS, req)
        self._requested = False

    def close(self) -> None:
        self.stop()
        if self._device is not None:
            with contextlib.suppress(OSError):
                self._device.close()
            self._device = None

    def fileno(self) -> int:
        """The node's descriptor, for a caller's own ``select()`` / poll loop."""
        return self._fd()

