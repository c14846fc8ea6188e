"""Pictures of the robot for ``percept snapshot``, drawn with OpenCV. No I/O but PNG writing.

Every picture is a BGR uint8 array with a title strip naming the device, the time (UTC) and
the units, and (plots) a metre grid and a scale bar. Plots map metres to pixels through a
:class:`PlotFrame` (x right, y up), which the tests use to find where a point was drawn.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.errors import PerceptError

__all__ = ["Picture", "PlotFrame", "SnapshotError", "image_to_bgr", "render_camera",
           "render_grid", "render_path", "render_scan", "stamp_text", "write_png"]

TITLE_PX = 44                      # title strip height [px]
MARGIN_PX = 40                     # plot margin [px]
FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE, BLACK, GREY = (255, 255, 255), (0, 0, 0), (128, 128, 128)
GRID_COLOUR = (225, 225, 225)
SCAN_COLOUR = (0, 0, 220)          # red points
WALL_COLOUR = (200, 120, 0)        # blue segments
ODOM_COLOUR = (0, 0, 220)
TRUTH_COLOUR = (0, 160, 0)


class SnapshotError(PerceptError):
    """A picture could not be made or written."""


@dataclass(frozen=True)
class PlotFrame:
    """Metres to pixels: ``scale`` [px/m]; metre point (x0, y0) at pixel (col0, row0)."""

    scale: float
    x0: float
    y0: float
    col0: float
    row0: float

    def to_px(self, x: float | np.ndarray, y: float | np.ndarray) -> tuple:
        """Pixel (col, row) [px, float] of metre point(s) (x, y) [m]."""
        return (self.col0 + (np.asarray(x) - self.x0) * self.scale,
                self.row0 - (np.asarray(y) - self.y0) * self.scale)


@dataclass
class Picture:
    """A rendered picture and (plots) its metre-to-pixel frame."""

    image: np.ndarray
    frame: PlotFrame | None = None


def stamp_text(stamp_ns: int | None) -> str:
    """``YYYY-mm-dd HH:MM:SS.mmm UTC`` of a wall-clock stamp [ns]; ``no stamp`` for None."""
    if not stamp_ns:
        return "no stamp"
    sec, ns = divmod(int(stamp_ns), 1_000_000_000)
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(sec)) + f".{ns // 1_000_000:03d} UTC"


def _title(image: np.ndarray, lines: Sequence[str]) -> None:
    cv2.rectangle(image, (0, 0), (image.shape[1] - 1, TITLE_PX - 1), (50, 50, 50), -1)
    for i, text in enumerate(lines[:2]):
        cv2.putText(image, text, (6, 18 + 20 * i), FONT, 0.5, WHITE, 1, cv2.LINE_AA)


def _canvas(width: int, height: int) -> np.ndarray:
    return np.full((height, width, 3), 255, np.uint8)


def _nice_step(span_m: float) -> float:
    """A grid step [m] of 1, 2 or 5 times a power of ten giving 4-10 lines over ``span_m``."""
    raw = max(span_m, 1e-6) / 8
    power = 10 ** math.floor(math.log10(raw))
    for factor in (1, 2, 5, 10):
        if factor * power >= raw:
            return factor * power
    return 10 * power


def _plot_frame(x_range: tuple[float, float], y_range: tuple[float, float],
                width: int, height: int) -> PlotFrame:
    """Equal-scale frame fitting the metre box into the plot area under the title."""
    (xa, xb), (ya, yb) = x_range, y_range
    area_w, area_h = width - 2 * MARGIN_PX, height - TITLE_PX - 2 * MARGIN_PX
    scale = min(area_w / max(xb - xa, 1e-6), area_h / max(yb - ya, 1e-6))
    col0 = MARGIN_PX + (area_w - (xb - xa) * scale) / 2
    row0 = TITLE_PX + MARGIN_PX + (area_h + (yb - ya) * scale) / 2
    return PlotFrame(scale, xa, ya, col0, row0)


def _pt(frame: PlotFrame, x: float, y: float) -> tuple[int, int]:
    col, row = frame.to_px(x, y)
    return int(round(float(col))), int(round(float(row)))


def _grid(image: np.ndarray, frame: PlotFrame, x_range: tuple[float, float],
          y_range: tuple[float, float]) -> float:
    """Metre grid with labels over the box; returns the step [m]."""
    step = _nice_step(max(x_range[1] - x_range[0], y_range[1] - y_range[0]))
    for x in np.arange(math.ceil(x_range[0] / step) * step, x_range[1] + 1e-9, step):
        a, b = _pt(frame, x, y_range[0]), _pt(frame, x, y_range[1])
        cv2.line(image, a, b, GRID_COLOUR, 1)
        cv2.putText(image, f"{x:g}", (a[0] - 8, a[1] + 14), FONT, 0.35, GREY, 1, cv2.LINE_AA)
    for y in np.arange(math.ceil(y_range[0] / step) * step, y_range[1] + 1e-9, step):
        a, b = _pt(frame, x_range[0], y), _pt(frame, x_range[1], y)
        cv2.line(image, a, b, GRID_COLOUR, 1)
        cv2.putText(image, f"{y:g}", (a[0] - 30, a[1] + 4), FONT, 0.35, GREY, 1, cv2.LINE_AA)
    return step


def _scale_bar(image: np.ndarray, frame: PlotFrame, length_m: float) -> None:
    """A bar of ``length_m`` [m] in the bottom-right corner, labelled."""
    h, w = image.shape[:2]
    px = int(round(length_m * frame.scale))
    right, row = w - MARGIN_PX // 2, h - 12
    cv2.line(image, (right - px, row), (right, row), BLACK, 2)
    for end in (right - px, right):
        cv2.line(image, (end, row - 4), (end, row + 4), BLACK, 2)
    cv2.putText(image, f"{length_m:g} m", (right - px, row - 6), FONT, 0.4, BLACK, 1,
                cv2.LINE_AA)


def _robot(image: np.ndarray, frame: PlotFrame, x: float = 0.0, y: float = 0.0,
           yaw: float = 0.0) -> None:
    """The robot as a triangle pointing along its +x."""
    r = 0.15
    tip = (x + r * math.cos(yaw), y + r * math.sin(yaw))
    left = (x + r * math.cos(yaw + 2.5), y + r * math.sin(yaw + 2.5))
    right = (x + r * math.cos(yaw - 2.5), y + r * math.sin(yaw - 2.5))
    pts = np.array([_pt(frame, *p) for p in (tip, left, right)], np.int32)
    cv2.polylines(image, [pts], True, BLACK, 1, cv2.LINE_AA)


def render_scan(points: np.ndarray, walls: Sequence[tuple[float, float, float, float]] = (),
                *, device: str, stamp_ns: int | None, extent_m: float | None = None,
                size_px: int = 800) -> Picture:
    """A laser scan's points (N, 2) [m, robot frame: x forward, y left] and wall segments
    ``(x1, y1, x2, y2)`` [m, robot frame], seen from above with x right and y up, over
    +-``extent_m`` [m] (default: the farthest point, rounded up to a whole metre)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    if extent_m is None:
        far = float(np.abs(pts).max()) if len(pts) else 1.0
        extent_m = max(1.0, math.ceil(far + 0.25))
    box = (-extent_m, extent_m)
    image = _canvas(size_px, size_px + TITLE_PX)
    frame = _plot_frame(box, box, size_px, size_px + TITLE_PX)
    step = _grid(image, frame, box, box)
    for x1, y1, x2, y2 in walls:
        cv2.line(image, _pt(frame, x1, y1), _pt(frame, x2, y2), WALL_COLOUR, 2, cv2.LINE_AA)
    if len(pts):
        cols, rows = frame.to_px(pts[:, 0], pts[:, 1])
        for c, r in zip(np.round(cols).astype(int), np.round(rows).astype(int), strict=True):
            cv2.circle(image, (int(c), int(r)), 2, SCAN_COLOUR, -1)
    _robot(image, frame)
    _scale_bar(image, frame, step)
    _title(image, [f"{device}: laser scan, {len(pts)} points (red), "
                   f"{len(walls)} walls (blue)",
                   f"{stamp_text(stamp_ns)}   robot frame, metres (x forward ->, y left ^), "
                   f"grid {step:g} m"])
    return Picture(image, frame)


def render_grid(data: np.ndarray, width: int, height: int, resolution_m: float,
                origin_xy: tuple[float, float], *, name: str, stamp_ns: int | None,
                size_px: int = 800, pose: tuple[float, float, float] | None = None) -> Picture:
    """An occupancy grid (``nav_msgs/OccupancyGrid`` data, row-major from the origin cell,
    -1 unknown, 0..100 occupied %) as grey levels: unknown mid-grey (128), free white,
    occupied black; ``resolution_m`` [m/cell], ``origin_xy`` [m]: the lower-left corner of
    cell (0, 0); ``pose`` (x, y [m], yaw [rad]) the robot's, drawn when given."""
    cells = np.asarray(data, np.int16).reshape(height, width)
    grey = np.where(cells < 0, 128, 255 - np.clip(cells, 0, 100) * 255 // 100).astype(np.uint8)
    ox, oy = origin_xy
    x_range = (ox, ox + width * resolution_m)
    y_range = (oy, oy + height * resolution_m)
    aspect = (y_range[1] - y_range[0]) / max(x_range[1] - x_range[0], 1e-9)
    w_px = size_px
    h_px = int(round((size_px - 2 * MARGIN_PX) * aspect)) + 2 * MARGIN_PX + TITLE_PX
    image = _canvas(w_px, h_px)
    frame = _plot_frame(x_range, y_range, w_px, h_px)
    # each cell a block of pixels: nearest-neighbour resampling of the flipped grid
    c0, r1 = _pt(frame, x_range[0], y_range[0])
    c1, r0 = _pt(frame, x_range[1], y_range[1])
    block = cv2.resize(grey[::-1], (c1 - c0, r1 - r0), interpolation=cv2.INTER_NEAREST)
    image[r0:r1, c0:c1] = block[:, :, None]
    step = _grid(image, frame, x_range, y_range)
    image[r0:r1, c0:c1] = np.minimum(image[r0:r1, c0:c1], block[:, :, None])   # grid under
    cv2.rectangle(image, (c0, r0), (c1 - 1, r1 - 1), BLACK, 1)
    if pose is not None:
        _robot(image, frame, *pose)
    _scale_bar(image, frame, step)
    _title(image, [f"{name}: occupancy grid {width} x {height} cells of {resolution_m:g} m "
                   "(black occupied, white free, grey unknown)",
                   f"{stamp_text(stamp_ns)}   map frame, metres, grid {step:g} m"])
    return Picture(image, frame)


def image_to_bgr(encoding: str, width: int, height: int, step: int, data: bytes | np.ndarray,
                 is_bigendian: bool = False) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image`` as BGR uint8 (h, w, 3): mono8, mono16, bgr8,
    rgb8, bgra8, rgba8, yuv422 (UYVY), yuv422_yuy2 (YUYV), 32FC1 (scaled min..max)."""
    raw = np.frombuffer(bytes(data), np.uint8) if not isinstance(data, np.ndarray) \
        else np.asarray(data, np.uint8).reshape(-1)
    per_px = {"mono8": 1, "mono16": 2, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4,
              "yuv422": 2, "yuv422_yuy2": 2, "32FC1": 4}
    if encoding not in per_px:
        raise SnapshotError(f"unsupported image encoding {encoding!r}")
    line = width * per_px[encoding]
    step = step or line
    if step < line or raw.size < step * (height - 1) + line:
        raise SnapshotError(f"{raw.size} bytes do not hold a {width} x {height} {encoding} "
                            f"image with rows {step} bytes apart")
    padded = np.zeros(step * height, np.uint8)
    padded[:min(raw.size, padded.size)] = raw[:padded.size]
    rows = padded.reshape(height, step)[:, :line]
    if encoding == "mono8":
        return cv2.cvtColor(np.ascontiguousarray(rows), cv2.COLOR_GRAY2BGR)
    if encoding == "mono16":
        values = np.ascontiguousarray(rows).view(">u2" if is_bigendian else "<u2")
        return cv2.cvtColor((values >> 8).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    if encoding == "32FC1":
        values = np.ascontiguousarray(rows).view(">f4" if is_bigendian else "<f4")
        finite = np.isfinite(values)
        lo, hi = (float(values[finite].min()), float(values[finite].max())) if finite.any() \
            else (0.0, 1.0)
        scaled = np.where(finite, (values - lo) * 255.0 / max(hi - lo, 1e-12), 0)
        return cv2.cvtColor(scaled.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    pixels = np.ascontiguousarray(rows).reshape(height, width, per_px[encoding])
    codes = {"rgb8": cv2.COLOR_RGB2BGR, "bgra8": cv2.COLOR_BGRA2BGR,
             "rgba8": cv2.COLOR_RGBA2BGR, "yuv422": cv2.COLOR_YUV2BGR_UYVY,
             "yuv422_yuy2": cv2.COLOR_YUV2BGR_YUYV}
    if encoding == "bgr8":
        return pixels.copy()
    return cv2.cvtColor(pixels, codes[encoding])


def render_camera(bgr: np.ndarray, *, device: str, stamp_ns: int | None,
                  encoding: str = "", boxes: Sequence[tuple[int, int, int, int, str]] = (),
                  landmarks: Sequence[tuple[str, float, float]] = (),
                  note: str = "") -> Picture:
    """A camera frame under a title strip, with boxes ``(x, y, w, h, label)`` [px] (the
    intruder detector's) in red and landmarks ``(name, x, y)`` [px] as green crosses."""
    h, w = bgr.shape[:2]
    image = _canvas(w, h + TITLE_PX)
    view = image[TITLE_PX:]
    view[:] = bgr
    for x, y, bw, bh, label in boxes:
        cv2.rectangle(view, (int(x), int(y)), (int(x + bw), int(y + bh)), (0, 0, 255), 2)
        cv2.putText(view, label, (int(x), max(12, int(y) - 4)), FONT, 0.5, (0, 0, 255), 1,
                    cv2.LINE_AA)
    for name, x, y in landmarks:
        centre = (int(round(x)), int(round(y)))
        cv2.drawMarker(view, centre, (0, 200, 0), cv2.MARKER_CROSS, 20, 2)
        cv2.putText(view, name, (centre[0] + 8, centre[1] - 8), FONT, 0.5, (0, 200, 0), 1,
                    cv2.LINE_AA)
    _title(image, [f"{device}: {w} x {h} px {encoding}".rstrip() + (f"   {note}" if note
                                                                      else ""),
                   f"{stamp_text(stamp_ns)}   image pixels (1 px = 1 px); "
                   f"{len(boxes)} intruder box(es) red, {len(landmarks)} landmark(s) green"])
    return Picture(image)


def render_path(odometry: np.ndarray, truth: np.ndarray | None = None, *, name: str,
                stamp_ns: int | None, size_px: int = 800,
                walls: np.ndarray | None = None) -> Picture:
    """The odometry path (N, 3: x, y [m], yaw [rad]; red) against the ground truth's (green)
    when given, and the world's wall segments (M, 4) [m] in grey, seen from above."""
    paths = [np.asarray(p, float).reshape(-1, 3) for p in (odometry, truth) if p is not None]
    xy = [p[:, :2] for p in paths if len(p)]
    if walls is not None and len(walls):
        xy.append(np.asarray(walls, float).reshape(-1, 2))
    everything = np.vstack(xy) if xy else np.zeros((1, 2))
    lo, hi = everything.min(axis=0) - 0.5, everything.max(axis=0) + 0.5
    span = max(float(max(hi - lo)), 2.0)
    mid = (lo + hi) / 2
    x_range = (float(mid[0] - span / 2), float(mid[0] + span / 2))
    y_range = (float(mid[1] - span / 2), float(mid[1] + span / 2))
    image = _canvas(size_px, size_px + TITLE_PX)
    frame = _plot_frame(x_range, y_range, size_px, size_px + TITLE_PX)
    step = _grid(image, frame, x_range, y_range)
    if walls is not None:
        for x1, y1, x2, y2 in np.asarray(walls, float).reshape(-1, 4):
            cv2.line(image, _pt(frame, x1, y1), _pt(frame, x2, y2), GREY, 2, cv2.LINE_AA)
    legend = []
    for path, colour, label in ((truth, TRUTH_COLOUR, "ground truth (green)"),
                                (odometry, ODOM_COLOUR, "odometry (red)")):
        if path is None or not len(path):
            continue
        p = np.asarray(path, float).reshape(-1, 3)
        cols, rows = frame.to_px(p[:, 0], p[:, 1])
        pts = np.column_stack((cols, rows)).round().astype(np.int32)
        cv2.polylines(image, [pts], False, colour, 2, cv2.LINE_AA)
        _robot(image, frame, *p[-1])
        legend.append(f"{label} {len(p)} poses")
    _scale_bar(image, frame, step)
    _title(image, [f"{name}: " + (", ".join(legend) or "no pose"),
                   f"{stamp_text(stamp_ns)}   odom/map frame, metres, grid {step:g} m"])
    return Picture(image, frame)


def write_png(path: str, picture: Picture | np.ndarray) -> str:
    """Write a picture as PNG; returns the path; SnapshotError when it cannot."""
    image = picture.image if isinstance(picture, Picture) else picture
    try:
        ok = cv2.imwrite(path, image)
    except cv2.error as exc:
        raise SnapshotError(f"cannot write {path}: {exc}") from exc
    if not ok:
        raise SnapshotError(f"cannot write {path}")
    return path
