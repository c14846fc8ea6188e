"""Laser-scan geometry: scan to points, driving-corridor check, split-and-merge line extraction.

Scans follow sensor_msgs/LaserScan as a SICK scanner defines them: scanner angle 0 is the
scanner's right, angles grow counter-clockwise, ray ``i`` is at ``angle_min + i *
angle_increment`` [rad], and ranges [m] use the REP 117 encoding (+inf no return, -inf too
close, NaN invalid). The mounting pose gives the robot-frame yaw of the scanner's *forward*
(90 degree) ray, so a ray at scanner angle ``theta`` points at robot-frame angle ``mount.yaw +
theta - pi/2``. The robot frame has x forward and y left.

Units are SI throughout (metres, radians, seconds). Pure numpy: no I/O, no clocks, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "CorridorResult",
    "LineSegment",
    "ScannerMount",
    "corridor_obstacle",
    "extract_lines",
    "fit_line",
    "scan_to_points",
]

_HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class ScannerMount:
    """Scanner pose on the robot: position ``x``, ``y`` [m] and the robot-frame yaw [rad] of the
    scanner's forward (90 degree) ray."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


def scan_to_points(
    ranges: ArrayLike,
    angle_min: float,
    angle_increment: float,
    mount: ScannerMount,
    range_min: float = 0.0,
    range_max: float = math.inf,
) -> np.ndarray:
    """Robot-frame points (N, 2) [m] of the valid returns of a scan, in scan order.

    ``ranges`` [m] is 1-D; ray ``i`` is at scanner angle ``angle_min + i * angle_increment``
    [rad]. Non-finite ranges (REP 117 +inf, -inf, NaN) and ranges outside ``[range_min,
    range_max]`` [m] are dropped.
    """
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 1:
        raise ValueError(f"ranges must be 1-D, got shape {r.shape}")
    if not (math.isfinite(angle_min) and math.isfinite(angle_increment)):
        raise ValueError("angle_min and angle_increment must be finite")
    keep = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    index = np.flatnonzero(keep)
    phi = mount.yaw - _HALF_PI + angle_min + angle_increment * index
    rk = r[index]
    return np.column_stack((mount.x + rk * np.cos(phi), mount.y + rk * np.sin(phi)))


@dataclass(frozen=True)
class CorridorResult:
    """Nearest obstacle in the driving corridor.

    ``distance_m`` [m] is measured along robot x from the robot front (+inf if none),
    ``time_to_collision_s`` [s] is ``distance_m / speed`` (+inf if none or not driving
    forward), ``point`` is the obstacle point (x, y) [m] in the robot frame or None.
    """

    distance_m: float
    time_to_collision_s: float
    point: tuple[float, float] | None


def corridor_obstacle(
    points: ArrayLike,
    half_width_m: float,
    speed_m_s: float,
    max_lookahead_m: float = math.inf,
    front_offset_m: float = 0.0,
) -> CorridorResult:
    """Nearest point of ``points`` (N, 2) [m, robot frame] inside the corridor ahead.

    The corridor is ``|y| <= half_width_m`` and ``x > front_offset_m`` (the robot front, [m]
    ahead of the robot origin); points at or behind the front are ignored. The distance is
    ``x - front_offset_m``; points farther than ``max_lookahead_m`` [m] are ignored.
    ``speed_m_s`` [m/s] is the forward speed; at ``<= 0`` the time to collision is +inf.
    """
    if not half_width_m >= 0.0:
        raise ValueError(f"half_width_m must be >= 0, got {half_width_m}")
    if not max_lookahead_m >= 0.0:
        raise ValueError(f"max_lookahead_m must be >= 0, got {max_lookahead_m}")
    if not math.isfinite(front_offset_m):
        raise ValueError(f"front_offset_m must be finite, got {front_offset_m}")
    pts = _as_points(points)
    dist = pts[:, 0] - front_offset_m
    inside = (np.abs(pts[:, 1]) <= half_width_m) & (dist > 0.0) & (dist <= max_lookahead_m)
    if not inside.any():
        return CorridorResult(math.inf, math.inf, None)
    candidates = np.flatnonzero(inside)
    best = int(candidates[np.argmin(dist[candidates])])
    d = float(dist[best])
    ttc = d / speed_m_s if speed_m_s > 0.0 else math.inf
    return CorridorResult(d, ttc, (float(pts[best, 0]), float(pts[best, 1])))


@dataclass(frozen=True)
class LineSegment:
    """A fitted line segment.

    Endpoints (``x1``, ``y1``) and (``x2``, ``y2``) [m] are the extreme points projected onto
    the fitted line, first in scan order. Normal form: ``x cos(alpha) + y sin(alpha) = r`` with
    ``alpha`` [rad] in [-pi, pi) and ``r`` >= 0 [m]. ``n_points`` points were fitted with RMS
    perpendicular error ``rms_m`` [m].
    """

    x1: float
    y1: float
    x2: float
    y2: float
    alpha: float
    r: float
    n_points: int
    rms_m: float

    @property
    def length_m(self) -> float:
        """Distance [m] between the endpoints."""
        return math.hypot(self.x2 - self.x1, self.y2 - self.y1)


def fit_line(points: ArrayLike) -> LineSegment:
    """Total-least-squares line through ``points`` (N >= 2, (N, 2) [m], in scan order)."""
    pts = _as_points(points)
    if len(pts) < 2:
        raise ValueError("a line fit needs at least two points")
    c = pts.mean(axis=0)
    d = pts - c
    sxx = float(d[:, 0] @ d[:, 0])
    syy = float(d[:, 1] @ d[:, 1])
    sxy = float(d[:, 0] @ d[:, 1])
    alpha = 0.5 * math.atan2(-2.0 * sxy, syy - sxx)
    r = c[0] * math.cos(alpha) + c[1] * math.sin(alpha)
    if r < 0.0:
        r, alpha = -r, alpha + math.pi
    alpha = (alpha + math.pi) % (2.0 * math.pi) - math.pi
    normal = np.array([math.cos(alpha), math.sin(alpha)])
    tangent = np.array([-normal[1], normal[0]])
    residual = pts @ normal - r
    t = pts @ tangent
    lo, hi = float(t.min()), float(t.max())
    t1, t2 = (lo, hi) if t[0] <= t[-1] else (hi, lo)
    foot = r * normal
    p1 = foot + t1 * tangent
    p2 = foot + t2 * tangent
    rms = float(np.sqrt(np.mean(residual * residual)))
    return LineSegment(float(p1[0]), float(p1[1]), float(p2[0]), float(p2[1]),
                       float(alpha), float(r), len(pts), rms)


def extract_lines(
    points_ordered: ArrayLike,
    split_threshold_m: float = 0.03,
    min_points: int = 6,
    merge_angle_rad: float = math.radians(3.0),
    merge_distance_m: float = 0.05,
    max_gap_m: float = 0.3,
    gap_factor: float = 5.0,
) -> list[LineSegment]:
    """Split-and-merge line segments from points (N, 2) [m] in scan order.

    1. The sequence is broken where consecutive points are farther apart than
       ``max(max_gap_m, gap_factor * median spacing)`` [m].
    2. Each piece is split at the point farthest from its chord while that distance exceeds
       ``split_threshold_m`` [m] (the split point goes to both halves); pieces with fewer than
       ``min_points`` points are dropped.
    3. Each piece gets a total-least-squares fit.
    4. Neighbours in scan order are merged (and refitted) when their directions differ by at
       most ``merge_angle_rad`` [rad], the gap between them is at most the break distance of step 1
       and all four endpoints lie within ``merge_distance_m`` [m] of the merged fit.

    Returns the segments in scan order.
    """
    if min_points < 2:
        raise ValueError(f"min_points must be >= 2, got {min_points}")
    if not split_threshold_m > 0.0:
        raise ValueError(f"split_threshold_m must be > 0, got {split_threshold_m}")
    pts = _as_points(points_ordered)
    if len(pts) < min_points:
        return []
    spacing = np.hypot(*np.diff(pts, axis=0).T)
    gap = max(max_gap_m, gap_factor * float(np.median(spacing)))
    breaks = np.flatnonzero(spacing > gap) + 1
    starts = np.concatenate(([0], breaks))
    stops = np.concatenate((breaks, [len(pts)]))

    pieces: list[tuple[int, int]] = []  # inclusive index ranges, in scan order
    for start, stop in zip(starts, stops, strict=True):
        if stop - start >= min_points:
            pieces.extend(_split(pts, int(start), int(stop) - 1, split_threshold_m, min_points))

    merged: list[tuple[list[tuple[int, int]], LineSegment]] = []
    for lo, hi in pieces:
        ranges = [(lo, hi)]
        line = fit_line(pts[lo:hi + 1])
        if merged:
            prev_ranges, prev_line = merged[-1]
            joined = _try_merge(pts, prev_ranges, prev_line, ranges, line, gap,
                                merge_angle_rad, merge_distance_m)
            if joined is not None:
                merged[-1] = joined
                continue
        merged.append((ranges, line))
    return [line for _, line in merged]


def _as_points(points: ArrayLike) -> np.ndarray:
    """``points`` as a float64 (N, 2) array."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.size == 0:
        return pts.reshape(0, 2)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    return pts


def _split(pts: np.ndarray, first: int, last: int, threshold: float,
           min_points: int) -> list[tuple[int, int]]:
    """Inclusive index ranges of ``pts[first..last]`` split until every chord fits."""
    out: list[tuple[int, int]] = []
    stack = [(first, last)]
    while stack:
        i, j = stack.pop()
        if j - i + 1 < min_points:
            continue
        a, b = pts[i], pts[j]
        chord = b - a
        length = math.hypot(chord[0], chord[1])
        w = pts[i + 1:j] - a
        if length > 0.0:
            dev = np.abs(w[:, 0] * chord[1] - w[:, 1] * chord[0]) / length
        else:
            dev = np.hypot(w[:, 0], w[:, 1])
        k = int(np.argmax(dev)) if len(dev) else -1
        if k < 0 or dev[k] <= threshold:
            out.append((i, j))
            continue
        k += i + 1
        stack.append((k, j))  # popped after (i, k): output stays in scan order
        stack.append((i, k))
    return out


def _try_merge(
    pts: np.ndarray,
    ranges_a: list[tuple[int, int]],
    line_a: LineSegment,
    ranges_b: list[tuple[int, int]],
    line_b: LineSegment,
    gap: float,
    max_angle: float,
    max_distance: float,
) -> tuple[list[tuple[int, int]], LineSegment] | None:
    """The merge of two neighbouring segments, or None if they are not collinear."""
    diff = abs((line_a.alpha - line_b.alpha + _HALF_PI) % math.pi - _HALF_PI)
    if diff > max_angle:
        return None
    last_a = pts[ranges_a[-1][1]]
    first_b = pts[ranges_b[0][0]]
    if math.hypot(*(first_b - last_a)) > gap:
        return None
    ranges = list(ranges_a)
    if ranges[-1][1] == ranges_b[0][0]:  # a shared split point: keep it once
        ranges[-1] = (ranges[-1][0], ranges_b[0][1])
        ranges.extend(ranges_b[1:])
    else:
        ranges.extend(ranges_b)
    union = np.concatenate([pts[lo:hi + 1] for lo, hi in ranges])
    line = fit_line(union)
    ends = np.array([[line_a.x1, line_a.y1], [line_a.x2, line_a.y2],
                     [line_b.x1, line_b.y1], [line_b.x2, line_b.y2]])
    normal = np.array([math.cos(line.alpha), math.sin(line.alpha)])
    if np.max(np.abs(ends @ normal - line.r)) > max_distance:
        return None
    return ranges, line
