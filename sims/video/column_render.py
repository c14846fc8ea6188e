"""Rendering a level camera with an undistorted lens a column at a time: the camera twins'
renderer, a few times cheaper than :meth:`sims.video.camera.CameraModel.render` for the same
image.

For such a camera (pitch 0, all distortion coefficients 0) the ray through site (row r, column c)
is (x_c, y_r, 1) with x_c = (c - cx) / fx and y_r = (r - cy) / fy, so:

- every site of column c looks along one vertical plane, at the horizontal angle
  ``phi_c = atan2(-x_c, 1)``: one ray per column through the world finds the wall the column
  sees, its range and the texture column (no fan of rays to interpolate, so occlusion edges
  fall where the column's own ray says);
- down the column, the wall's texture row is linear in y_r
  (:mod:`sims.video.render_kernels`), between the rows where the ray reaches the floor and the
  ceiling;
- the floor (sites with y_r > 0) and the ceiling (y_r < 0) are planes: their texture coordinates
  are a homography of (c, r), so OpenCV's ``warpPerspective`` draws each in one call straight
  from its block of the atlas (clamped to the block, as the reference clips to the planes'
  extent).

The walls are then written over the floor and the ceiling. A monochrome camera samples a luma
atlas (the reference's weights 0.299 / 0.587 / 0.114 applied to the texels once), so its image
has one plane. Both return what the reference returns, as float32 linear values lit by
``lights(t)``; they differ from it by rounding (< 0.1 grey level) and at occlusion edges and the
wall's top and bottom rows, where the reference interpolates between the rays of its fan (a
fraction of a percent of the sites; tests bound both). A camera with pitch or distortion uses the
reference.

Units: metres, radians; site coordinates with site centres at integers. No I/O.
"""

from __future__ import annotations

import math
import threading

import cv2
import numpy as np

from sims.video import render_kernels
from sims.video.camera import ATLAS_ONE, CameraModel, wall_hits
from sims.video.scene import TextureAtlas
from sims.world import Pose2D, World

__all__ = ["ColumnRenderer", "applies_to", "luma_texels"]

LUMA = np.array([0.299, 0.587, 0.114])

_LUMA_LOCK = threading.Lock()
_LUMA: dict[int, tuple[TextureAtlas, np.ndarray]] = {}


def applies_to(camera: CameraModel) -> bool:
    """Whether ``camera`` is level (pitch 0) with an undistorted lens: the column renderer's
    case."""
    return camera.pitch_rad == 0.0 and not np.any(camera.lens.distortion)


def luma_texels(atlas: TextureAtlas) -> np.ndarray:
    """The atlas's texels as luma, (rows, cols) uint16 (cached per atlas)."""
    with _LUMA_LOCK:
        entry = _LUMA.get(id(atlas))
        if entry is not None and entry[0] is atlas:
            return entry[1]
    luma = np.rint(atlas.texels @ LUMA).astype(np.uint16)
    with _LUMA_LOCK:
        if len(_LUMA) >= 4:
            _LUMA.clear()
        _LUMA[id(atlas)] = (atlas, luma)
    return luma


class ColumnRenderer:
    """Renders ``camera`` (level, undistorted) in ``atlas``, in colour (3 channels, the
    reference's layout) or as luma (one plane), into float32 images."""

    def __init__(self, camera: CameraModel, atlas: TextureAtlas, colour: bool = True) -> None:
        if not applies_to(camera):
            raise ValueError("the column renderer needs a level camera with no distortion")
        self.camera = camera
        self.atlas = atlas
        self.colour = colour
        texels = atlas.texels if colour else luma_texels(atlas)
        self.texels = texels
        planar = texels if texels.ndim == 3 else texels[..., None]
        # column-major copy for the walls: a texel column contiguous
        self.texels_t = np.ascontiguousarray(planar.transpose(1, 0, 2))
        cols = camera.sensor.sites_h
        cx, _ = camera.principal_point
        self.x = (np.arange(cols, dtype=np.float64) - cx) / camera.fx
        self.phi = np.arctan2(-self.x, 1.0)
        self.horizontal = np.hypot(1.0, self.x)
        if not 0.0 < camera.height_m < atlas.wall_height_m:
            raise ValueError("the camera must be above the floor and below the ceiling")
        self._kernel = render_kernels.kernel()

    def render(self, world: World, pose: Pose2D, lights: float,
               rows: slice | None = None) -> np.ndarray:
        """The sensor rows ``rows`` (None: all) seen from ``pose`` (the camera's pose in the
        world) under the illumination gain ``lights``: float32 (n_rows, sites_h, 3) in colour,
        (n_rows, sites_h) as luma."""
        cam = self.camera
        start, stop, step = (rows or slice(None)).indices(cam.sensor.sites_v)
        n = len(range(start, stop, step))
        cols = cam.sensor.sites_h
        _, cy = cam.principal_point
        y0, dy = (start - cy) / cam.fy, step / cam.fy
        shape = (n, cols, 3) if self.colour else (n, cols)
        buf = np.empty(shape, np.uint16)
        ranges, u, v = self._wall_hits(world, pose)
        # the rows each column's wall spans: the floor and the ceiling are drawn only in the
        # bands of rows some column sees them in
        atlas = self.atlas
        h = cam.height_m
        above = atlas.wall_height_m - h
        with np.errstate(divide="ignore"):
            lo = np.ceil((-above * self.horizontal / ranges - y0) / dy)
            hi = np.floor((h * self.horizontal / ranges - y0) / dy)
        ceiling_rows = int(min(max(lo.max(), 0), n))
        floor_from = int(min(max(hi.min() + 1, 0), n))
        # field rows j < split see up (the ceiling), j >= split down (the floor)
        split = min(max(math.floor((cy - start) / step) + 1, 0), n)
        first = max(floor_from, split)
        if first < n:
            self._plane(buf[first:], pose, y0 + dy * first, dy, h, atlas.texel_m,
                        atlas.floor_origin, atlas.floor_shape)
        last = min(ceiling_rows, split)
        if last > 0:
            self._plane(buf[:last], pose, y0, dy, h - atlas.wall_height_m,
                        atlas.ceiling_texel_m, atlas.ceiling_origin, atlas.ceiling_shape)
        planar = buf if buf.ndim == 3 else buf[..., None]
        if self._kernel is not None:
            self._kernel(planar, self.texels_t, ranges, u, v, self.horizontal, y0, dy, h,
                         above, 1.0 / atlas.texel_m)
        else:                 # numba missing or unable to compile here
            _wall_columns_numpy(planar, self.texels_t, ranges, u, v, self.horizontal, y0, dy,
                                h, above, 1.0 / atlas.texel_m)
        return np.multiply(buf, np.float32(lights / ATLAS_ONE), dtype=np.float32)

    def _plane(self, dst: np.ndarray, pose: Pose2D, y_first: float, dy: float, drop_m: float,
               tau: float, origin: tuple[int, int], shape: tuple[int, int]) -> None:
        """Warp the floor (``drop_m`` = the camera's height) or the ceiling (``drop_m`` < 0:
        minus its height above the camera) into ``dst``, whose first row has normalised row
        ``y_first`` and each next one ``dy`` more.

        The plane point of site (c, j) in the world is ``pose + drop_m / y * R(yaw) (1, -x)``
        with x = (c - cx) / fx, y = y_first + dy * j; its texel coordinate in the block is
        ``(X - xmin) / tau - 0.5``: a ratio of affine functions of (c, j), the homography M."""
        cam = self.camera
        cx, _ = cam.principal_point
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        (xmin, ymin) = self.atlas.plane_min
        k = 1.0 / tau
        bx = k * (pose.x - xmin) - 0.5          # texel x of the camera's foot (y term)
        by = k * (pose.y - ymin) - 0.5
        khd = k * drop_m
        # x = (col - cx) / fx: coefficients of col and 1 in x
        xa, xb = 1.0 / cam.fx, -cx / cam.fx
        m = np.array([
            [khd * s * xa, bx * dy, bx * y_first + khd * (c + s * xb)],
            [-khd * c * xa, by * dy, by * y_first + khd * (s - c * xb)],
            [0.0, dy, y_first],
        ])
        ox, oy = origin
        src = self.texels[oy:oy + shape[0], ox:ox + shape[1]]
        cv2.warpPerspective(src, m, (dst.shape[1], dst.shape[0]), dst=dst,
                            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_REPLICATE)

    def _wall_hits(self, world: World, pose: Pose2D
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per column: the horizontal range [m] to the wall its ray meets (inf: none), the
        wall's atlas x and the atlas y of the camera's height on it."""
        atlas = self.atlas
        cols = len(self.phi)
        ranges = np.full(cols, np.inf)
        u = np.zeros(cols)
        v = np.zeros(cols)
        if len(world.segments):
            hit, k, reach, wall_x = wall_hits(world, atlas, pose, self.phi)
            ranges[hit] = reach
            u[hit] = wall_x
            v[hit] = (atlas.wall_origin[k, 1] + (atlas.wall_height_m - self.camera.height_m)
                      / atlas.texel_m - 0.5)
        return ranges, u, v


def _wall_columns_numpy(out: np.ndarray, texels_t: np.ndarray, ranges: np.ndarray,
                        u: np.ndarray, v: np.ndarray, horizontal: np.ndarray, y0: float,
                        dy: float, below_m: float, above_m: float, inv_tau: float) -> None:
    """:func:`sims.video.render_kernels._wall_columns` a column at a time in numpy."""
    rows = out.shape[0]
    width, height = texels_t.shape[:2]
    j = np.arange(rows)
    for c in np.flatnonzero(np.isfinite(ranges)):
        reach, h = ranges[c], horizontal[c]
        lo, hi = -above_m * h / reach, below_m * h / reach
        j_lo = max(math.ceil((lo - y0) / dy), 0)
        j_hi = min(math.floor((hi - y0) / dy), rows - 1)
        if j_lo > j_hi:
            continue
        x0 = min(max(math.floor(u[c]), 0), width - 2)
        wx = min(max(u[c] - x0, 0.0), 1.0)
        gain_y = reach / h * inv_tau
        y = v[c] + gain_y * (y0 + dy * j[j_lo:j_hi + 1])
        y_0 = np.clip(np.floor(y).astype(np.intp), 0, height - 2)
        wy = np.clip(y - y_0, 0.0, 1.0)[:, None]
        col0 = texels_t[x0].astype(np.float64)
        col1 = texels_t[x0 + 1].astype(np.float64)
        left = col0[y_0] + wy * (col0[y_0 + 1] - col0[y_0])
        right = col1[y_0] + wy * (col1[y_0 + 1] - col1[y_0])
        out[j_lo:j_hi + 1, c] = np.floor(left + wx * (right - left) + 0.5)
