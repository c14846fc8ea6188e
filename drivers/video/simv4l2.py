"""The frame-grabber twin's device, reached the way V4L2 is reached: ``simv4l2://<socket>``.

No machine that runs the tests has ``/dev/video*``, so the twin's capture device is served
over a Unix ``SOCK_SEQPACKET`` socket with V4L2's semantics, and this module is the
:class:`~drivers.video.source.FrameSource` that opens it. One message per packet, UTF-8
JSON objects:

- request ``{"op": <name>, ...}``, one reply each: ``{"ok": true, ...}`` or
  ``{"ok": false, "errno": "EINVAL", "message": "..."}``. Ops are the ioctls the session
  uses: ``querycap``, ``s_input``, ``s_std``, ``querystd``, ``s_fmt``, ``g_fmt``,
  ``cropcap``, ``reqbufs`` (the reply carries the buffer memory as a memfd in SCM_RIGHTS:
  ``count`` buffers of ``length`` bytes back to back, mapped read-only, like MMAP
  buffers), ``qbuf``, ``streamon``, ``streamoff``.
- event ``{"ev": "buf", "index", "bytesused", "sequence", "ts_ns", "flags", "field"}``:
  the device filled a queued buffer (what DQBUF returns); events may arrive between a
  request and its reply.

The server is :mod:`sims.video.v4l2_server`; both ends share :func:`pack` / :func:`unpack`.
"""

from __future__ import annotations

import collections
import contextlib
import json
import mmap
import os
import select
import socket
import time
from fractions import Fraction
from typing import Any

from drivers.errors import DeviceNotFound, DeviceTimeout, TransportError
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
)

SCHEME = "simv4l2://"
MAX_PACKET = 65536
REPLY_TIMEOUT_S = 2.0


def pack(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode()


def unpack(packet: bytes) -> dict[str, Any]:
    message = json.loads(packet)
    if not isinstance(message, dict):
        raise ValueError("a message is a JSON object")
    return message


def socket_path(url: str) -> str:
    """The socket path of a ``simv4l2://`` URL (``simv4l2:///run/x.sock`` -> ``/run/x.sock``)."""
    if not url.startswith(SCHEME):
        raise ValueError(f"not a {SCHEME} URL: {url!r}")
    return url[len(SCHEME):]


def _rect(values: list[int]) -> Rect:
    return Rect(*(int(v) for v in values))


class SimV4l2Source:
    """A :class:`~drivers.video.source.FrameSource` on the twin's device socket."""

    def __init__(self, url: str, reply_timeout_s: float = REPLY_TIMEOUT_S) -> None:
        self.path = socket_path(url)
        self.reply_timeout_s = reply_timeout_s
        self._sock: socket.socket | None = None
        self._events: collections.deque[dict[str, Any]] = collections.deque()
        self._map: mmap.mmap | None = None
        self._length = 0

    # --- wire ----------------------------------------------------------------------------
    def _socket(self) -> socket.socket:
        if self._sock is None:
            raise TransportError(f"{self.path}: not open")
        return self._sock

    def _receive(self, timeout_s: float) -> tuple[dict[str, Any], list[int]] | None:
        sock = self._socket()
        ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
        if not ready:
            return None
        try:
            data, fds = socket.recv_fds(sock, MAX_PACKET, 1)[:2]
        except OSError as exc:
            raise TransportError(f"{self.path}: {exc}") from exc
        if not data:
            raise TransportError(f"{self.path}: the device went away")
        try:
            return unpack(data), list(fds)
        except ValueError as exc:
            for fd in fds:
                os.close(fd)
            raise TransportError(f"{self.path}: unreadable message: {exc}") from exc

    def _call(self, op: str, **args: Any) -> tuple[dict[str, Any], list[int]]:
        sock = self._socket()
        try:
            sock.send(pack({"op": op, **args}))
        except OSError as exc:
            raise TransportError(f"{self.path}: {exc}") from exc
        deadline = time.monotonic() + self.reply_timeout_s
        while True:
            got = self._receive(deadline - time.monotonic())
            if got is None:
                raise DeviceTimeout(f"{self.path}: no reply to {op}")
            message, fds = got
            if "ev" in message:
                self._events.append(message)
                continue
            if not message.get("ok"):
                for fd in fds:
                    os.close(fd)
                self._raise(op, message)
            return message, fds

    def _raise(self, op: str, reply: dict[str, Any]) -> None:
        code = str(reply.get("errno", "EIO"))
        text = f"{self.path}: {op}: {code} {reply.get('message', '')}".rstrip()
        if code == "EINVAL":
            raise FormatRefused(text)
        if code == "ENOLINK":
            raise NoSignal(text)
        if code in ("ENODEV", "ENOENT"):
            raise DeviceNotFound(text)
        if code in ("EBUSY", "EIO"):
            raise TransportError(text)
        raise VideoError(text)

    # --- FrameSource -----------------------------------------------------------------------
    def open(self) -> DeviceInfo:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            sock.connect(self.path)
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            sock.close()
            raise DeviceNotFound(f"{self.path}: {exc.strerror}") from exc
        except OSError as exc:
            sock.close()
            raise TransportError(f"{self.path}: {exc}") from exc
        self._sock = sock
        try:
            reply, _ = self._call("querycap")
        except Exception:
            self.close()
            raise
        return DeviceInfo(driver=reply["driver"], card=reply["card"],
                          bus_info=reply["bus_info"], inputs=tuple(reply["inputs"]),
                          streaming=bool(reply["streaming"]))

    def set_input(self, index: int) -> None:
        self._call("s_input", index=index)

    def set_standard(self, std_id: int) -> None:
        self._call("s_std", std=std_id)

    def query_standard(self) -> int:
        return int(self._call("querystd")[0]["std"])

    def set_format(self, request: FormatRequest) -> CaptureFormat:
        reply, _ = self._call("s_fmt", width=request.width, height=request.height,
                              fourcc=request.fourcc, field=request.field)
        return CaptureFormat(width=reply["width"], height=reply["height"],
                             fourcc=reply["fourcc"], field=reply["field"],
                             bytesperline=reply["bytesperline"], sizeimage=reply["sizeimage"])

    def crop_capability(self) -> CropCapability:
        reply, _ = self._call("cropcap")
        num, den = reply["pixelaspect"]
        return CropCapability(bounds=_rect(reply["bounds"]), defrect=_rect(reply["defrect"]),
                              pixelaspect=Fraction(num, den))

    def start(self, buffers: int) -> int:
        reply, fds = self._call("reqbufs", count=buffers)
        if len(fds) != 1:
            for fd in fds:
                os.close(fd)
            raise TransportError(f"{self.path}: reqbufs came without its buffer memory")
        count, self._length = int(reply["count"]), int(reply["length"])
        try:
            self._map = mmap.mmap(fds[0], count * self._length, prot=mmap.PROT_READ)
        finally:
            os.close(fds[0])
        for index in range(count):
            self._call("qbuf", index=index)
        self._call("streamon")
        return count

    def dequeue(self, timeout_s: float) -> CapturedBuffer | None:
        deadline = time.monotonic() + timeout_s
        while not self._events:
            got = self._receive(deadline - time.monotonic())
            if got is None:
                return None
            message, fds = got
            for fd in fds:
                os.close(fd)
            if "ev" in message:
                self._events.append(message)
        event = self._events.popleft()
        if self._map is None:
            raise TransportError(f"{self.path}: a buffer arrived before reqbufs")
        index = int(event["index"])
        start = index * self._length
        data = memoryview(self._map)[start:start + int(event["bytesused"])]
        return CapturedBuffer(index=index, data=data, bytesused=int(event["bytesused"]),
                              sequence=int(event["sequence"]), timestamp_ns=int(event["ts_ns"]),
                              flags=int(event["flags"]), field=int(event["field"]))

    def requeue(self, buffer: CapturedBuffer) -> None:
        buffer.data.release()
        self._call("qbuf", index=buffer.index)

    def stop(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(TransportError, DeviceTimeout):
                self._call("streamoff")
        self._events.clear()
        if self._map is not None:
            # a frame view still held keeps the map alive until it goes
            with contextlib.suppress(BufferError):
                self._map.close()
            self._map = None

    def close(self) -> None:
        self.stop()
        if self._sock is not None:
            self._sock.close()
            self._sock = None

