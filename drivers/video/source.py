"""The capture-device interface every frame-grabber backend implements.

A :class:`FrameSource` is what V4L2 offers a capture application, reduced to the calls the
session needs, in the order the reference gives (open, S_INPUT, S_STD before formats, S_FMT
with an explicit field, read back G_FMT and CROPCAP, request buffers, stream, dequeue and
requeue). Backends: :mod:`drivers.video.v4l2` (a kernel device through linuxpy) and
:mod:`drivers.video.simv4l2` (the frame-grabber twin's device over a Unix socket with shared
buffers). Constants are the kernel's (``videodev2.h``).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Protocol

from drivers.errors import DriverError

# enum v4l2_field
FIELD_ANY = 0
FIELD_NONE = 1
FIELD_TOP = 2
FIELD_BOTTOM = 3
FIELD_INTERLACED = 4
FIELD_SEQ_TB = 5
FIELD_SEQ_BT = 6
FIELD_ALTERNATE = 7
FIELD_INTERLACED_TB = 8
FIELD_INTERLACED_BT = 9

FIELD_NAMES = {
    "any": FIELD_ANY, "none": FIELD_NONE, "top": FIELD_TOP, "bottom": FIELD_BOTTOM,
    "interlaced": FIELD_INTERLACED, "seq_tb": FIELD_SEQ_TB, "seq_bt": FIELD_SEQ_BT,
    "alternate": FIELD_ALTERNATE, "interlaced_tb": FIELD_INTERLACED_TB,
    "interlaced_bt": FIELD_INTERLACED_BT,
}

# struct v4l2_buffer flags
BUF_FLAG_ERROR = 0x0040
BUF_FLAG_TIMESTAMP_MASK = 0xE000
BUF_FLAG_TIMESTAMP_UNKNOWN = 0x0000
BUF_FLAG_TIMESTAMP_MONOTONIC = 0x2000
BUF_FLAG_TIMESTAMP_COPY = 0x4000
BUF_FLAG_TSTAMP_SRC_MASK = 0x70000
BUF_FLAG_TSTAMP_SRC_EOF = 0x00000
BUF_FLAG_TSTAMP_SRC_SOE = 0x10000

# v4l2_std_id
STD_PAL = 0x0000_00FF
STD_NTSC_M = 0x0000_B000


def fourcc_code(fourcc: str) -> int:
    """The little-endian 32-bit code of a four-character pixel format name."""
    raw = fourcc.encode("ascii")
    if len(raw) != 4:
        raise ValueError(f"a fourcc has four characters, got {fourcc!r}")
    return int.from_bytes(raw, "little")


def fourcc_name(code: int) -> str:
    return code.to_bytes(4, "little").decode("ascii", "replace")


class VideoError(DriverError):
    """Root of the frame-grabber errors (itself a driver error)."""


class FormatRefused(VideoError):
    """The device cannot capture the asked input, standard, format or field mode."""


class NoSignal(VideoError):
    """The grabber sees no video on the selected input (QUERYSTD finds no standard)."""


@dataclass(frozen=True)
class DeviceInfo:
    """VIDIOC_QUERYCAP plus the inputs (VIDIOC_ENUMINPUT names)."""

    driver: str
    card: str
    bus_info: str
    inputs: tuple[str, ...]
    streaming: bool  # V4L2_CAP_STREAMING: MMAP buffers with real sequence and timestamps


@dataclass(frozen=True)
class FormatRequest:
    """What S_FMT asks for: size [px], pixel format (``GREY``, ``YUYV``, ``UYVY``), field."""

    width: int
    height: int
    fourcc: str
    field: int


@dataclass(frozen=True)
class CaptureFormat:
    """What the driver granted (G_FMT after S_FMT): size, format, field, line and image bytes."""

    width: int
    height: int
    fourcc: str
    field: int
    bytesperline: int
    sizeimage: int


@dataclass(frozen=True)
class Rect:
    left: int
    top: int
    width: int
    height: int


@dataclass(frozen=True)
class CropCapability:
    """VIDIOC_CROPCAP: capture bounds, default crop, and ``pixelaspect`` as V4L2 gives it
    (the ratio **y / x** of a pixel's height to its width: 54/59 for BT.601 PAL)."""

    bounds: Rect
    defrect: Rect
    pixelaspect: Fraction


@dataclass(frozen=True)
class CapturedBuffer:
    """One dequeued buffer (VIDIOC_DQBUF): its bytes and the metadata the driver filled.

    ``timestamp_ns`` is in the clock the flags name (CLOCK_MONOTONIC for vb2 drivers), at the
    event the source flag names (EOF: the last pixel received). ``sequence`` counts frames
    including dropped ones; in ALTERNATE both fields of a frame share it. ``field`` is the
    buffer's own field (TOP or BOTTOM in ALTERNATE). The data stays valid until the buffer is
    requeued.
    """

    index: int
    data: memoryview
    bytesused: int
    sequence: int
    timestamp_ns: int
    flags: int
    field: int


class FrameSource(Protocol):
    """A capture device. Not thread-safe: one session thread drives it."""

    def open(self) -> DeviceInfo: ...
    def set_input(self, index: int) -> None: ...
    def set_standard(self, std_id: int) -> None: ...
    def query_standard(self) -> int: ...   # 0: no signal
    def set_format(self, request: FormatRequest) -> CaptureFormat: ...
    def crop_capability(self) -> CropCapability: ...
    def start(self, buffers: int) -> int: ...   # returns the buffers granted
    def dequeue(self, timeout_s: float) -> CapturedBuffer | None: ...
    def requeue(self, buffer: CapturedBuffer) -> None: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...
