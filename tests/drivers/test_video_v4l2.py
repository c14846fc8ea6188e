"""V4l2Source at the ioctl level, linuxpy-style: ``fcntl.ioctl``, ``os.open``, ``mmap`` and
``select`` are patched; a small fake answers the ioctls the backend makes. No /dev/video."""

from __future__ import annotations

import ctypes
import errno
import fcntl
import mmap
import os
import select
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
from linuxpy.video import raw

from drivers.errors import DeviceNotFound, TransportError
from drivers.video import v4l2
from drivers.video.source import (
    BUF_FLAG_TIMESTAMP_MONOTONIC,
    FIELD_ALTERNATE,
    FIELD_SEQ_TB,
    FIELD_TOP,
    FormatRefused,
    FormatRequest,
    fourcc_code,
)

NODE = "/dev/video-fake0"
IOC = raw.IOC


class FakeGrabber:
    """Answers ioctls like a BT.601 PAL grabber; records what it was sent."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.fmt: tuple[int, int, int, int] = (0, 0, 0, 0)   # width, height, fourcc, field
        self.queued: list[int] = []
        self.filled: list[dict[str, int]] = []
        self.fail: dict[str, int] = {}

    def ioctl(self, fd: int, request: int, arg: Any = 0, *rest: Any) -> int:
        name = IOC(request).name
        if name in self.fail:
            raise OSError(self.fail[name], os.strerror(self.fail[name]))
        handler = getattr(self, f"do_{name.lower()}", None)
        value = handler(arg) if handler else None
        self.calls.append((name, value))
        return 0

    def do_querycap(self, caps: raw.v4l2_capability) -> None:
        caps.driver, caps.card, caps.bus_info = b"fakegrab", b"Fake PAL grabber", b"PCI:0"
        caps.capabilities = v4l2.CAP_DEVICE_CAPS | v4l2.CAP_STREAMING | 0x1
        caps.device_caps = v4l2.CAP_STREAMING | 0x1

    def do_enuminput(self, inp: raw.v4l2_input) -> int:
        if inp.index >= 2:
            raise OSError(errno.EINVAL, "no such input")
        inp.name = (b"Composite0", b"S-Video")[inp.index]
        return inp.index

    def do_s_input(self, index: ctypes.c_int) -> int:
        return index.value

    def do_s_std(self, std: Any) -> tuple[type, int]:
        return type(std), std.value

    def do_querystd(self, std: ctypes.c_uint64) -> None:
        std.value = 0xFF

    def do_s_fmt(self, f: raw.v4l2_format) -> tuple[int, int]:
        if f.type != 1:
            raise OSError(errno.EINVAL, "not capture")
        self.fmt = (f.fmt.pix.width, f.fmt.pix.height, f.fmt.pix.pixelformat, f.fmt.pix.field)
        return f.fmt.pix.field, f.fmt.pix.pixelformat

    def do_g_fmt(self, f: raw.v4l2_format) -> None:
        width, height, fourcc, field = self.fmt
        f.fmt.pix.width, f.fmt.pix.height = width, height
        f.fmt.pix.pixelformat, f.fmt.pix.field = fourcc, field
        f.fmt.pix.bytesperline, f.fmt.pix.sizeimage = 2 * width, 2 * width * height

    def do_cropcap(self, crop: raw.v4l2_cropcap) -> None:
        crop.bounds.width, crop.bounds.height = 720, 576
        crop.defrect.left, crop.defrect.width, crop.defrect.height = 0, 720, 576
        crop.pixelaspect.numerator, crop.pixelaspect.denominator = 54, 59

    def do_reqbufs(self, req: raw.v4l2_requestbuffers) -> int:
        req.count = min(req.count, 3)
        return req.count

    def do_querybuf(self, buf: raw.v4l2_buffer) -> None:
        buf.length = 4096
        buf.m.offset = buf.index * 4096

    def do_qbuf(self, buf: raw.v4l2_buffer) -> int:
        self.queued.append(buf.index)
        return buf.index

    def do_dqbuf(self, buf: raw.v4l2_buffer) -> None:
        if not self.filled:
            raise OSError(errno.EAGAIN, "nothing yet")
        for key, value in self.filled.pop(0).items():
            if key == "secs":
                buf.timestamp.secs = value
            elif key == "usecs":
                buf.timestamp.usecs = value
            else:
                setattr(buf, key, value)
        self.queued.remove(buf.index)


@pytest.fixture
def grabber(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> FakeGrabber:
    fake = FakeGrabber()
    backing = tmp_path / "video"
    backing.write_bytes(b"")
    real_open, real_mmap = os.open, mmap.mmap

    def fake_open(path: Any, flags: int, *args: Any, **kwargs: Any) -> int:
        if str(path) == NODE:
            return real_open(backing, os.O_RDWR)
        return real_open(path, flags, *args, **kwargs)

    def fake_mmap(fd: int, length: int, *args: Any, **kwargs: Any) -> mmap.mmap:
        region = real_mmap(-1, length)
        region[:8] = kwargs.get("offset", 0).to_bytes(8, "little")   # which buffer it is
        return region

    def fake_select(r: list[int], w: list[int], x: list[int], timeout: float) -> tuple:
        return (r if fake.filled else []), [], []

    monkeypatch.setattr(fcntl, "ioctl", fake.ioctl)
    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(mmap, "mmap", fake_mmap)
    monkeypatch.setattr(select, "select", fake_select)
    return fake


def test_open_queries_capabilities_and_inputs(grabber: FakeGrabber) -> None:
    source = v4l2.V4l2Source(NODE)
    info = source.open()
    assert info.driver == "fakegrab" and info.card == "Fake PAL grabber"
    assert info.inputs == ("Composite0", "S-Video") and info.streaming
    source.close()


def test_std_is_a_u64_and_s_fmt_carries_the_field(grabber: FakeGrabber) -> None:
    source = v4l2.V4l2Source(NODE)
    source.open()
    source.set_input(1)
    source.set_standard(0xFF)
    assert source.query_standard() == 0xFF
    got = source.set_format(FormatRequest(720, 576, "YUYV", FIELD_SEQ_TB))
    calls = dict(grabber.calls)
    assert calls["S_INPUT"] == 1
    assert calls["S_STD"] == (ctypes.c_uint64, 0xFF)
    assert calls["S_FMT"] == (FIELD_SEQ_TB, fourcc_code("YUYV"))
    assert (got.width, got.height, got.fourcc, got.field) == (720, 576, "YUYV", FIELD_SEQ_TB)
    assert (got.bytesperline, got.sizeimage) == (1440, 1440 * 576)
    crop = source.crop_capability()
    assert crop.pixelaspect == Fraction(54, 59) and crop.defrect.width == 720
    source.close()


def test_stream_dequeue_requeue(grabber: FakeGrabber) -> None:
    source = v4l2.V4l2Source(NODE)
    source.open()
    assert source.start(6) == 3                  # the driver granted 3
    assert grabber.queued == [0, 1, 2]
    assert [name for name, _ in grabber.calls][-1] == "STREAMON"
    assert source.dequeue(0.1) is None           # nothing ready: no frame, no error
    grabber.filled.append({"index": 1, "bytesused": 1000, "sequence": 7,
                           "secs": 12, "usecs": 345_678, "field": FIELD_TOP,
                           "flags": BUF_FLAG_TIMESTAMP_MONOTONIC | 0x1})
    buffer = source.dequeue(0.1)
    assert buffer is not None
    assert (buffer.index, buffer.bytesused, buffer.sequence) == (1, 1000, 7)
    assert buffer.timestamp_ns == 12_345_678_000
    assert buffer.flags == BUF_FLAG_TIMESTAMP_MONOTONIC | 0x1 and buffer.field == FIELD_TOP
    assert len(buffer.data) == 1000
    assert int.from_bytes(buffer.data[:8], "little") == 4096     # buffer 1's own mapping
    assert grabber.queued == [0, 2]
    source.requeue(buffer)
    assert grabber.queued == [0, 2, 1]
    source.stop()
    names = [name for name, _ in grabber.calls]
    assert names[-2:] == ["STREAMOFF", "REQBUFS"] and grabber.calls[-1][1] == 0
    source.close()


def test_errors_map_to_the_driver_tree(grabber: FakeGrabber) -> None:
    source = v4l2.V4l2Source(NODE)
    source.open()
    grabber.fail["S_FMT"] = errno.EINVAL
    with pytest.raises(FormatRefused):
        source.set_format(FormatRequest(720, 576, "GREY", FIELD_ALTERNATE))
    grabber.fail["S_STD"] = errno.EINVAL
    with pytest.raises(FormatRefused):
        source.set_standard(0xB000)
    grabber.fail["STREAMON"] = errno.EBUSY
    with pytest.raises(TransportError):
        source.start(4)
    del grabber.fail["STREAMON"]
    source.start(4)
    grabber.filled.append({"index": 0})
    grabber.fail["DQBUF"] = errno.ENODEV          # unplugged while streaming
    with pytest.raises(DeviceNotFound):
        source.dequeue(0.1)
    source.close()


def test_missing_node_is_device_not_found(grabber: FakeGrabber, monkeypatch: pytest.MonkeyPatch,
                                          tmp_path: Path) -> None:
    with pytest.raises(DeviceNotFound):
        v4l2.V4l2Source(str(tmp_path / "video9")).open()      # ENOENT
    real_open = os.open

    def gone(path: Any, flags: int, *args: Any, **kwargs: Any) -> int:
        if str(path) == NODE:
            raise OSError(errno.ENODEV, "No such device")
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", gone)
    with pytest.raises(DeviceNotFound):
        v4l2.V4l2Source(NODE).open()
