"""Pixel-format and field handling on numpy arrays. No I/O.

Layouts: an image is ``(rows, cols)`` (grey) or ``(rows, cols, 3)`` (colour), row 0 = top.
YUYV (V4L2 ``YUYV``, a.k.a. YUY2) is 2 bytes per pixel, ``Y0 Cb Y1 Cr`` per pixel pair, so a
line of ``width`` pixels is ``2 * width`` bytes; viewed as ``(height, width, 2)`` channel 0 is
Y and channel 1 alternates Cb, Cr.

Range: decoders (SAA711x, TVP5150, ADV7180) deliver BT.601 **studio range** (Y black 16, white
235; Cb/Cr 16..240, 128 = no colour), and OpenCV's ``COLOR_YUV2BGR_YUYV`` / ``..RGB..`` already
assume it (Y' = 1.164 (Y - 16), BT.601 matrix): Y = 235 comes out 255, Y = 16 comes out 0,
checked in the tests. No rescaling is added for bgr8 / rgb8. ``mono8`` is the Y plane exactly
as captured (studio range, like a ``GREY`` capture); :func:`studio_to_full` expands it.

Fields: frame row ``r`` of an interlaced frame belongs to the top field (``r`` even, field line
``r // 2``) or the bottom field (``r`` odd). V4L2 ``INTERLACED`` / ``INTERLACED_TB`` /
``INTERLACED_BT`` differ only in temporal order, not in layout. ``SEQ_TB`` buffers hold the
top field's lines, then the bottom field's; ``SEQ_BT`` the bottom field first (each: the older
field first in memory).
"""

from __future__ import annotations

import cv2
import numpy as np

from drivers.video.source import (
    FIELD_BOTTOM,
    FIELD_INTERLACED,
    FIELD_INTERLACED_BT,
    FIELD_INTERLACED_TB,
    FIELD_SEQ_BT,
    FIELD_SEQ_TB,
    FIELD_TOP,
)

ENCODINGS = ("mono8", "bgr8", "rgb8")
_CVT = {"bgr8": cv2.COLOR_YUV2BGR_YUYV, "rgb8": cv2.COLOR_YUV2RGB_YUYV}
_STUDIO_LUT = np.clip(np.round((np.arange(256) - 16) * 255.0 / 219.0), 0, 255).astype(np.uint8)


def _plane(data: bytes | bytearray | memoryview | np.ndarray, width: int, height: int,
           bytesperline: int, channels: int) -> np.ndarray:
    """A ``(height, width, channels)`` uint8 view of a packed buffer with stride
    ``bytesperline`` (channels == 1: ``(height, width)``). No copy."""
    line = width * channels
    stride = bytesperline or line
    if stride < line:
        raise ValueError(f"bytesperline {stride} < {line} bytes of a {width} px line")
    flat = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) \
        else data.reshape(-1).view(np.uint8)
    need = stride * (height - 1) + line
    if flat.size < need:
        raise ValueError(f"{flat.size} bytes, a {width}x{height} image needs {need}")
    shape = (height, width) if channels == 1 else (height, width, channels)
    strides = (stride, 1) if channels == 1 else (stride, channels, 1)
    return np.lib.stride_tricks.as_strided(flat, shape=shape, strides=strides, writeable=False)


def grey_view(data: bytes | bytearray | memoryview | np.ndarray, width: int, height: int,
              bytesperline: int = 0) -> np.ndarray:
    """A read-only ``(height, width)`` uint8 view of a ``GREY`` buffer (rows ``bytesperline``
    apart; 0 = packed). No copy: valid while ``data`` is."""
    return _plane(data, width, height, bytesperline, 1)


def yuyv_view(data: bytes | bytearray | memoryview | np.ndarray, width: int, height: int,
              bytesperline: int = 0) -> np.ndarray:
    """A read-only ``(height, width, 2)`` uint8 view of a YUYV buffer. No copy."""
    if width % 2:
        raise ValueError(f"YUYV needs an even width, got {width}")
    return _plane(data, width, height, bytesperline, 2)


def yuyv_to(data: bytes | bytearray | memoryview | np.ndarray, width: int, height: int,
            encoding: str, bytesperline: int = 0) -> np.ndarray:
    """Convert a YUYV image to a new array: ``mono8`` (the Y plane, ``(h, w)``, studio range)
    or ``bgr8`` / ``rgb8`` (``(h, w, 3)``, full range 0..255). ``data`` may be a buffer or a
    ``(h, w, 2)`` / ``(h, 2 w)`` uint8 array."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding {encoding!r} not one of {ENCODINGS}")
    if isinstance(data, np.ndarray) and data.ndim >= 2:
        yuyv = data.reshape(height, width, 2)
    else:
        yuyv = yuyv_view(data, width, height, bytesperline)
    if encoding == "mono8":
        return np.ascontiguousarray(yuyv[:, :, 0])
    return cv2.cvtColor(yuyv, _CVT[encoding])


def studio_to_full(y: np.ndarray) -> np.ndarray:
    """Expand studio-range luma (16..235) to full range (0..255), uint8, clipped (a new
    array; ``cv2.LUT``, 4x numpy's gather)."""
    return cv2.LUT(np.ascontiguousarray(y), _STUDIO_LUT)


# --- fields --------------------------------------------------------------------------------

_INTERLEAVED = (FIELD_INTERLACED, FIELD_INTERLACED_TB, FIELD_INTERLACED_BT)


def split_fields(frame: np.ndarray, field_mode: int) -> tuple[np.ndarray, np.ndarray]:
    """``(top, bottom)`` fields of a two-field buffer viewed as ``(rows, cols[, 3])``: rows
    interleaved (INTERLACED, _TB, _BT: top = rows 0, 2, ..) or stacked (SEQ_TB: top field
    in the first half; SEQ_BT: bottom field in the first half). Views, no copy."""
    rows = frame.shape[0]
    if rows % 2:
        raise ValueError(f"a two-field buffer has an even number of rows, got {rows}")
    half = rows // 2
    if field_mode in _INTERLEAVED:
        return frame[0::2], frame[1::2]
    if field_mode == FIELD_SEQ_TB:
        return frame[:half], frame[half:]
    if field_mode == FIELD_SEQ_BT:
        return frame[half:], frame[:half]
    raise ValueError(f"field mode {field_mode} does not hold two fields")


def weave(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """Interleave two fields into a frame: top on rows 0, 2, .., bottom on rows 1, 3, .."""
    if top.shape != bottom.shape or top.dtype != bottom.dtype:
        raise ValueError(f"fields differ: {top.shape} {top.dtype} vs {bottom.shape} "
                         f"{bottom.dtype}")
    frame = np.empty((2 * top.shape[0], *top.shape[1:]), dtype=top.dtype)
    frame[0::2] = top
    frame[1::2] = bottom
    return frame


def _parity(parity: str | int) -> int:
    if parity in ("top", FIELD_TOP):
        return FIELD_TOP
    if parity in ("bottom", FIELD_BOTTOM):
        return FIELD_BOTTOM
    raise ValueError(f"parity is 'top' or 'bottom' (or FIELD_TOP / FIELD_BOTTOM), got {parity!r}")


def bob(field: np.ndarray, parity: str | int) -> np.ndarray:
    """Line-double one field (``(n, cols[, 3])``) to a ``2 n`` row frame with its lines at
    their true rows: a top field's line ``i`` is frame row ``2 i``, a bottom field's row
    ``2 i + 1``; the rows between are the mean of the lines above and below (linear
    interpolation), the one edge row without a neighbour repeats its nearest line. So both
    fields of a static scene bob to the same frame within interpolation error. uint8 means
    are rounded half up (so are other integer types); floats stay floats."""
    which = _parity(parity)
    n = field.shape[0]
    out = np.empty((2 * n, *field.shape[1:]), dtype=field.dtype)
    own, between = (out[0::2], out[1::2]) if which == FIELD_TOP else (out[1::2], out[0::2])
    own[...] = field
    # between rows: top -> rows 1, 3, .., 2n-3 = mean(i, i+1), row 2n-1 = line n-1
    #               bottom -> rows 2, 4, .., 2n-2 = mean(i-1, i), row 0 = line 0
    inner = between[:-1] if which == FIELD_TOP else between[1:]
    if field.dtype == np.uint8:
        acc = np.add(field[:-1], field[1:], dtype=np.uint16)
        acc += 1
        np.right_shift(acc, 1, out=acc)
        inner[...] = acc
    elif np.issubdtype(field.dtype, np.floating):
        np.add(field[:-1], field[1:], out=inner)
        inner *= 0.5
    else:
        inner[...] = (field[:-1].astype(np.int64) + field[1:] + 1) // 2
    if which == FIELD_TOP:
        between[-1] = field[-1]
    else:
        between[0] = field[0]
    return out
