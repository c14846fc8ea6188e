"""Optic flow, focus of expansion and time to contact (chapter 8.10).

Conventions: images are (rows, cols) arrays, row 0 at the top; pixel centres sit at integer
coordinates (OpenCV/ROS), a point is (x, y) = (column, row). Flow is the displacement of the
brightness pattern from ``prev`` to ``next`` in pixels per frame, (vx, vy) along (x, y). Camera
frame: x right, y down, z forward; metres, seconds.

* :func:`lucas_kanade` solves the 2 x 2 normal equations of equation 8.6 over a square window
  around every pixel (or every ``stride``-th pixel), with the window sums taken by box filters
  (or integral images).
  Where the system is ill-conditioned (the aperture problem, figure 8.24) only the normal flow,
  the component along the dominant gradient, is returned, and flagged. The estimate is refined
  coarse to fine over an image pyramid, warping ``next`` by the current flow at each level, so
  motions of many pixels converge.
* :func:`focus_of_expansion`: each flow vector defines a line through its point; the focus of
  expansion (equation 8.4) is the point nearest to all lines in least squares, with outliers
  reweighted away.
* :func:`time_to_contact`: for a translating camera the flow points away from the FOE with
  speed |p - F| / tau (equation 8.3 with 8.4); tau from a robust fit over many vectors.
  Over the whole field that is a blend of every surface in view (in a room, mostly the near
  floor and side walls).
* :func:`time_to_contact_ahead`: the time to contact of the surface the camera heads for,
  from the vectors within a radius of the FOE only, over a baseline of one or more frames
  (:func:`flow_near` measures the flow of that region against an older reference frame, where
  the flow of one frame is too small to measure), with its standard error and a status
  (:data:`TAU_OK`, :data:`TAU_NO_FOE`, :data:`TAU_FEW_VECTORS`).
* :func:`motion_field`: the exact image displacement of known 3-D points under a known camera
  motion (the discrete form of equation 8.3), the ground truth the estimators are scored against.

Pure numpy / OpenCV (filters, pyramids, remapping, box filters as building blocks), no I/O.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "FLOW_FULL",
    "FLOW_NONE",
    "FLOW_NORMAL",
    "TAU_FEW_VECTORS",
    "TAU_NO_FOE",
    "TAU_OK",
    "TauAhead",
    "flow_grid",
    "flow_near",
    "flow_vectors",
    "focus_of_expansion",
    "lucas_kanade",
    "motion_field",
    "time_to_contact",
    "time_to_contact_ahead",
]

FLOW_NONE = 0
"""``valid`` code: no flow (flat window, or the match left the image); vx = vy = NaN."""
FLOW_FULL = 1
"""``valid`` code: full flow, the 2 x 2 system was well conditioned."""
FLOW_NORMAL = 2
"""``valid`` code: normal flow only (aperture problem): (vx, vy) is the component of the motion
along the window's dominant gradient direction; the component along the edge is unknown."""

TAU_OK = 0
"""``status`` of :class:`TauAhead`: tau was estimated."""
TAU_NO_FOE = 1
"""``status``: no focus of expansion (the field is no translation, e.g. turning, or it has too
few vectors to fix one); tau is NaN."""
TAU_FEW_VECTORS = 2
"""``status``: fewer than ``min_vectors`` trustworthy vectors around the FOE (a plain surface
ahead, the FOE near or beyond the image border, or most vectors rejected as outliers); tau is
NaN."""

# Gauss-Newton steps at the coarsest pyramid level, in multiples of ``iterations``.
_COARSEST_STEPS = 3
# Tukey biweight constant and Huber constant (in robust standard deviations).
_TUKEY = 4.685
_HUBER = 1.345
# Median absolute deviation to standard deviation of a normal distribution.
_MAD = 1.4826


def _grey(image: ArrayLike) -> np.ndarray:
    """float32 (rows, cols) intensity in [0, 1] units: integer images are divided by their
    type's maximum, float images are taken as they are; colour (rows, cols, 3) is RGB and
    becomes luma (0.299 R + 0.587 G + 0.114 B)."""
    a = np.asarray(image)
    scale = 1.0
    if np.issubdtype(a.dtype, np.integer):
        scale = 1.0 / float(np.iinfo(a.dtype).max)
    a = a.astype(np.float32, copy=False)
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    elif a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim != 2:
        raise ValueError(f"expected a (rows, cols) or (rows, cols, 3) image, got {a.shape}")
    if scale != 1.0:
        a = a * np.float32(scale)
    return np.ascontiguousarray(a)


def flow_grid(shape: tuple[int, ...], stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel columns and rows (1-D int arrays) where :func:`lucas_kanade` with ``stride``
    samples an image of ``shape`` = (rows, cols, ...): ``stride // 2 + k * stride``."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    off = stride // 2
    return np.arange(off, shape[1], stride), np.arange(off, shape[0], stride)


@lru_cache(maxsize=16)
def _pixel_grid(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 (rows, cols) x and y coordinates of every pixel (read-only, cached)."""
    x, y = np.meshgrid(np.arange(cols, dtype=np.float32), np.arange(rows, dtype=np.float32))
    x.setflags(write=False)
    y.setflags(write=False)
    return x, y


class _Solver:
    """Per-window 2 x 2 systems of one pyramid level, A = [[a, b], [b, c]] (window means):
    its inverse where it is well conditioned, the rank-1 pseudo-inverse e e^T / l1 along the
    dominant gradient direction e where only the normal flow is defined, zero where the window
    is flat."""

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, min_eigen: float,
                 min_ratio: float) -> None:
        self.na, self.nb, self.nc = -a, -b, -c
        half_trace = a + c
        half_trace *= 0.5
        half_diff = a - c
        half_diff *= 0.5
        spread = cv2.magnitude(half_diff, b)
        big = half_trace + spread
        small = np.subtract(half_trace, spread, out=half_trace)
        full = small >= min_eigen
        full &= small >= min_ratio * big
        normal = big >= min_eigen
        normal &= ~full
        tiny = np.float32(1e-30)                       # keeps the unused reciprocals finite
        inv_det = np.maximum(small * big, tiny)        # det = l1 l2
        cv2.divide(1.0, inv_det, dst=inv_det)
        inv_det *= full
        # Normal flow: e e^T / l1 = (I / 2 + [[h, b], [b, -h]] / (2 s)) / l1, with h the half
        # difference and s the spread (s > 0 wherever only the normal flow is defined).
        half_inv = np.maximum(big, tiny, out=big)
        cv2.divide(0.5, half_inv, dst=half_inv)
        half_inv *= normal
        w = np.maximum(spread, tiny)
        cv2.divide(half_inv, w, dst=w)
        hw = half_diff * w
        self.m11 = c * inv_det + half_inv + hw
        self.m22 = a * inv_det + half_inv - hw
        self.m12 = (w - inv_det) * b
        self.half_diff, self.spread, self.b = half_diff, spread, b
        self.flag = normal.view(np.uint8) << 1
        self.flag |= full.view(np.uint8)               # FLOW_NONE 0, FLOW_FULL 1, FLOW_NORMAL 2

    def update(self, vx: np.ndarray, vy: np.ndarray, r1: np.ndarray, r2: np.ndarray) -> None:
        """One Gauss-Newton step on the flow (``vx``, ``vy``) in place: with (r1, r2) the window
        sums of :meth:`_Level.residual_sums` (overwritten), the new flow solves A v = r (full
        flow) or its projection on the dominant gradient (normal flow); flat windows keep their
        flow."""
        cv2.accumulateProduct(self.na, vx, r1)
        cv2.accumulateProduct(self.nb, vy, r1)        # r1 - (a vx + b vy)
        cv2.accumulateProduct(self.nb, vx, r2)
        cv2.accumulateProduct(self.nc, vy, r2)        # r2 - (b vx + c vy)
        cv2.accumulateProduct(self.m11, r1, vx)
        cv2.accumulateProduct(self.m12, r2, vx)
        cv2.accumulateProduct(self.m12, r1, vy)
        cv2.accumulateProduct(self.m22, r2, vy)

    def project_normal(self, vx: np.ndarray, vy: np.ndarray) -> None:
        """Replace (vx, vy) in place by its component along the dominant gradient direction e
        where only the normal flow is defined."""
        where = np.nonzero(self.flag == FLOW_NORMAL)
        if not len(where[0]):
            return
        spread = self.spread[where]
        cos2 = self.half_diff[where] / spread
        sin2 = self.b[where] / spread
        p11, p22, p12 = 0.5 + 0.5 * cos2, 0.5 - 0.5 * cos2, 0.5 * sin2     # e e^T
        x, y = vx[where], vy[where]
        vx[where] = p11 * x + p12 * y
        vy[where] = p12 * x + p22 * y


def _box(image: np.ndarray, window: int) -> np.ndarray:
    return cv2.boxFilter(image, -1, (window, window), normalize=True,
                         borderType=cv2.BORDER_REFLECT_101)


def _gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spatial derivatives [intensity / px] by the 3 x 3 Scharr operator (scaled to be exact on
    a linear ramp)."""
    gx = cv2.Scharr(image, cv2.CV_32F, 1, 0, scale=1.0 / 32.0, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Scharr(image, cv2.CV_32F, 0, 1, scale=1.0 / 32.0, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


class _GridBox:
    """Window means at the points of a strided grid from an integral image (windows clipped
    at the image border, divided by the pixels they keep)."""

    def __init__(self, shape: tuple[int, int], stride: int, window: int) -> None:
        half = window // 2
        cols, rows = flow_grid(shape, stride)
        self.r0 = np.clip(rows - half, 0, shape[0])[:, None]
        self.r1 = np.clip(rows + half + 1, 0, shape[0])[:, None]
        self.c0 = np.clip(cols - half, 0, shape[1])[None, :]
        self.c1 = np.clip(cols + half + 1, 0, shape[1])[None, :]
        self.inv_area = (1.0 / ((self.r1 - self.r0) * (self.c1 - self.c0))).astype(np.float32)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        s = cv2.integral(image, sdepth=cv2.CV_64F)
        total = s[self.r1, self.c1] - s[self.r0, self.c1] - s[self.r1, self.c0] + s[self.r0,
                                                                                    self.c0]
        return total.astype(np.float32) * self.inv_area


class _Level:
    """One pyramid level: ``prev`` and ``next``, the derivatives of ``prev``, scratch buffers
    for the per-iteration products, and the window mean: a box filter at every pixel, or
    ``grid`` (a :class:`_GridBox`) at the points of a strided grid only."""

    def __init__(self, prev: np.ndarray, nxt: np.ndarray, window: int,
                 grid: _GridBox | None) -> None:
        self.prev, self.next, self.window, self.grid = prev, nxt, window, grid
        self.gx, self.gy = _gradients(prev)
        self.x, self.y = _pixel_grid(*prev.shape)
        self.map_x = np.empty_like(prev)
        self.map_y = np.empty_like(prev)
        self.s = np.empty_like(prev)
        self.q = np.empty_like(prev)

    def mean(self, image: np.ndarray) -> np.ndarray:
        """Window means of ``image`` at every solution point."""
        return _box(image, self.window) if self.grid is None else self.grid(image)

    def structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Window means of I_x^2, I_x I_y, I_y^2."""
        gx, gy, q = self.gx, self.gy, self.q
        out = []
        for u, v in ((gx, gx), (gx, gy), (gy, gy)):
            cv2.multiply(u, v, dst=q)
            out.append(self.mean(q))
        return out[0], out[1], out[2]

    def _drop_outside(self, s: np.ndarray, fx: np.ndarray, fy: np.ndarray) -> None:
        """Zero the temporal differences ``s`` of pixels whose warped position left ``next``
        (their samples are replicated border, not data): they then only hold the window at
        its current flow, a damped step that converges to the flow of the pixels inside.
        Only a border band as wide as the largest flow can leave, so only that is checked."""
        rows, cols = s.shape
        reach = 0.0
        for f in (fx, fy):
            lo, hi, _, _ = cv2.minMaxLoc(f)
            reach = max(reach, -lo, hi)
        if reach <= 0.0:
            return
        band = min(int(math.ceil(reach)) + 1, (min(rows, cols) + 1) // 2)
        for sel in ((slice(0, band), slice(None)), (slice(rows - band, rows), slice(None)),
                    (slice(band, rows - band), slice(0, band)),
                    (slice(band, rows - band), slice(cols - band, cols))):
            mx, my = self.map_x[sel], self.map_y[sel]
            out = (mx < 0.0) | (mx > cols - 1.0) | (my < 0.0) | (my > rows - 1.0)
            s[sel][out] = 0.0

    def residual_sums(self, fx: np.ndarray, fy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Right-hand side of every window's normal equations, linearised about each pixel's
        own flow (``fx``, ``fy``, dense): window means of grad I (grad I . v - I_t), with
        I_t = next(x + v) - prev(x).

        The classical iteration warps a whole window by its centre's flow v_p; warping every
        pixel q by its own v_q instead (one remap serves all windows) differs by
        grad I . (v_p - v_q), and the grad I . v term puts that back to first order, so the
        window sums match the classical ones (and the iteration stays stable where the flow
        varies within a window)."""
        gx, gy, s, q = self.gx, self.gy, self.s, self.q
        cv2.add(self.x, fx, dst=self.map_x)
        cv2.add(self.y, fy, dst=self.map_y)
        warped = cv2.remap(self.next, self.map_x, self.map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        cv2.subtract(self.prev, warped, dst=s)
        self._drop_outside(s, fx, fy)
        cv2.accumulateProduct(gx, fx, s)
        cv2.accumulateProduct(gy, fy, s)
        cv2.multiply(gx, s, dst=q)
        r1 = self.mean(q)
        cv2.multiply(gy, s, dst=q)
        r2 = self.mean(q)
        return r1, r2


def lucas_kanade(prev: ArrayLike, next: ArrayLike, window: int = 15, *, stride: int = 1,
                 levels: int = 3, iterations: int = 2, min_eigen: float = 1e-5,
                 min_ratio: float = 0.01, sigma: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lucas-Kanade optic flow from ``prev`` to ``next`` (equations 8.5 and 8.6).

    For each window S_p of ``window`` x ``window`` pixels (odd) the flow v minimising
    sum (I_x v_x + I_y v_y + I_t)^2 solves A v = b with A = [[sum I_x^2, sum I_x I_y],
    [sum I_x I_y, sum I_y^2]], b = -[sum I_x I_t, sum I_y I_t] (equation 8.6), in closed form
    per window. I_x, I_y are Scharr derivatives of ``prev``, I_t the difference of ``next``
    warped by the current estimate and ``prev``. The window sums are box filters of the
    product images (``cv2.boxFilter``), or with a ``stride`` integral images read at the grid
    points only; windows are clipped at the image border there, reflected elsewhere. Pixels
    whose warped position leaves ``next`` drop out of the sums.

    Iteration: each Gauss-Newton step warps ``next`` by the current flow of every pixel (one
    ``cv2.remap``) and linearises the difference to the window centre's flow, so the sums
    equal the classical per-window ones to first order (see :meth:`_Level.residual_sums`).
    Pyramid: ``levels`` coarser levels by ``cv2.pyrDown`` (0 = a single level; 3 is
    ``calcOpticalFlowPyrLK(maxLevel=3)``), the same ``window`` at each, ``iterations`` steps
    per level (three times as many at the coarsest, which starts from zero flow), the flow
    carried to the next finer level doubled. A step converges from a few pixels away, so
    motions of up to about 2 * 2**levels px are safe (19 px needed ``levels`` = 3 in the
    bench). With ``stride`` > 1 only the finest level is solved at the :func:`flow_grid`
    points (coarser levels stay dense; the warp interpolates the grid). ``sigma`` > 0 first
    smooths both images with that Gaussian [px] (against noise and aliasing in small images;
    0 = off).

    Conditioning, with A divided by the window's pixel count (units (intensity / px)^2, with
    intensity in [0, 1]) and eigenvalues l1 >= l2: full flow (``valid`` =
    :data:`FLOW_FULL` = 1) where l2 >= ``min_eigen`` and l2 >= ``min_ratio`` * l1; where only
    l1 >= ``min_eigen`` (a straight edge: the aperture problem of figure 8.24) the normal flow,
    the projection of the motion on the dominant gradient direction (:data:`FLOW_NORMAL` = 2);
    elsewhere (a flat window, or a match outside the image) :data:`FLOW_NONE` = 0 with
    vx = vy = NaN. ``min_eigen`` = 1e-5 is about four times the gradient variance of 50 dB
    sensor noise.

    ``prev``, ``next``: (rows, cols) grey or (rows, cols, 3) RGB, any real dtype (integers are
    scaled to [0, 1] by their type's maximum, floats taken as they are). Returns (vx, vy,
    valid): float32, float32 [px / frame] and uint8 arrays of shape (rows, cols), or with a
    stride (len(rows of flow_grid), len(columns of flow_grid)).
    """
    if window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd size >= 3, got {window}")
    if levels < 0 or iterations < 1:
        raise ValueError("levels must be >= 0 and iterations >= 1")
    i0, i1 = _grey(prev), _grey(next)
    if i0.shape != i1.shape:
        raise ValueError(f"images differ in shape: {i0.shape} and {i1.shape}")
    if sigma > 0.0:
        i0 = cv2.GaussianBlur(i0, (0, 0), sigma)
        i1 = cv2.GaussianBlur(i1, (0, 0), sigma)
    rows, cols = i0.shape
    cx, cy = flow_grid(i0.shape, stride)
    if len(cx) == 0 or len(cy) == 0:
        empty = np.zeros((len(cy), len(cx)), np.float32)
        return empty, empty.copy(), empty.astype(np.uint8)
    pyr0, pyr1 = [i0], [i1]
    for _ in range(levels):
        if min(pyr0[-1].shape) < 2 * 3:
            break
        pyr0.append(cv2.pyrDown(pyr0[-1]))
        pyr1.append(cv2.pyrDown(pyr1[-1]))

    fx = fy = np.zeros(pyr0[-1].shape, np.float32)   # dense flow at the current level
    for level in range(len(pyr0) - 1, -1, -1):
        on_grid = level == 0 and stride > 1
        lv = _Level(pyr0[level], pyr1[level], window,
                    _GridBox(i0.shape, stride, window) if on_grid else None)
        shape = lv.prev.shape
        if fx.shape != shape:
            size = (shape[1], shape[0])
            fx = cv2.pyrUp(fx, dstsize=size) * np.float32(2.0)
            fy = cv2.pyrUp(fy, dstsize=size) * np.float32(2.0)
        else:
            fx, fy = fx.copy(), fy.copy()
        solver = _Solver(*lv.structure(), min_eigen, min_ratio)
        vx, vy = (fx[cy[:, None], cx[None, :]], fy[cy[:, None], cx[None, :]]) if on_grid else (
            fx, fy)
        # The coarsest level starts from zero flow and costs little: it gets more steps.
        coarsest = level == len(pyr0) - 1 and level > 0
        steps = iterations * (_COARSEST_STEPS if coarsest else 1)
        for k in range(steps):
            solver.update(vx, vy, *lv.residual_sums(fx, fy))
            if on_grid and k + 1 < steps:
                # The warp needs the flow near each pixel only (its error is linearised away).
                fx = cv2.resize(vx, (cols, rows), interpolation=cv2.INTER_LINEAR)
                fy = cv2.resize(vy, (cols, rows), interpolation=cv2.INTER_LINEAR)

    solver.project_normal(vx, vy)
    valid = solver.flag
    tx = vx + cx[None, :].astype(np.float32)
    ty = vy + cy[:, None].astype(np.float32)
    with np.errstate(invalid="ignore"):
        left = (tx < -0.5) | (tx > cols - 0.5) | (ty < -0.5) | (ty > rows - 0.5)
    valid[left] = FLOW_NONE
    none = valid == FLOW_NONE
    vx[none] = np.nan
    vy[none] = np.nan
    return vx, vy, valid


def flow_vectors(vx: np.ndarray, vy: np.ndarray, valid: np.ndarray, stride: int = 1,
                 flag: int = FLOW_FULL) -> tuple[np.ndarray, np.ndarray]:
    """The (points, flows), each (N, 2) float64 [px] and [px / frame], of the entries of a
    :func:`lucas_kanade` result (computed with ``stride``, so entry (i, j) sits at the
    :func:`flow_grid` point (stride // 2 + j * stride, stride // 2 + i * stride)) whose
    ``valid`` equals ``flag``."""
    cols, rows = flow_grid((vx.shape[0] * stride, vx.shape[1] * stride), stride)
    rows, cols = rows[: vx.shape[0]], cols[: vx.shape[1]]
    r, c = np.nonzero(valid == flag)
    points = np.stack([cols[c], rows[r]], axis=1).astype(np.float64)
    flows = np.stack([vx[r, c], vy[r, c]], axis=1).astype(np.float64)
    return points, flows


def _robust_weights(residuals: np.ndarray, tukey: bool) -> np.ndarray:
    """Huber or Tukey-biweight IRLS weights of ``residuals`` scaled by their MAD."""
    scale = _MAD * float(np.median(np.abs(residuals)))
    if not scale > 0.0:
        return np.ones_like(residuals)
    u = np.abs(residuals) / scale
    if tukey:
        w = 1.0 - (u / _TUKEY) ** 2
        return np.where(u < _TUKEY, w * w, 0.0)
    return np.where(u <= _HUBER, 1.0, _HUBER / np.maximum(u, _HUBER))


def _as_vectors(points: ArrayLike, flows: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, np.float64).reshape(-1, 2)
    f = np.asarray(flows, np.float64).reshape(-1, 2)
    if p.shape != f.shape:
        raise ValueError(f"points {p.shape} and flows {f.shape} differ")
    keep = np.isfinite(p).all(axis=1) & np.isfinite(f).all(axis=1)
    return p[keep], f[keep]


def focus_of_expansion(points: ArrayLike, flows: ArrayLike, *, iterations: int = 8,
                       min_flow: float = 0.01, min_spread: float = 1e-3
                       ) -> tuple[float, float, float]:
    """The focus of expansion (x, y) [px] of a translational flow field and its residual.

    Each vector f_i at p_i defines the line through p_i along f_i; F minimises the sum of
    squared perpendicular distances n_i . (F - p_i), n_i the unit normal of f_i, one 2 x 2
    linear system. Iteratively reweighted (Huber, then Tukey biweight with a MAD scale) so
    mismatched vectors and independently moving things drop out. Vectors shorter than
    ``min_flow`` [px] have no direction and are ignored. ``points`` and ``flows`` are (N, 2)
    (x, y) [px] and [px / frame] (NaN rows ignored).

    Returns (x, y, residual): the FOE (also the focus of contraction of a receding camera) and
    the weighted RMS perpendicular distance [px] of the vectors to it. (NaN, NaN, NaN) when the
    lines do not fix a point (fewer than two directions; e.g. a pure sideways motion or a
    rotation, FOE at infinity): the normal matrix's eigenvalue ratio below ``min_spread``.
    """
    p, f = _as_vectors(points, flows)
    length = np.hypot(f[:, 0], f[:, 1])
    keep = length >= min_flow
    p, f, length = p[keep], f[keep], length[keep]
    nan = (math.nan, math.nan, math.nan)
    if len(p) < 2:
        return nan
    n = np.stack([-f[:, 1], f[:, 0]], axis=1) / length[:, None]
    offset = np.einsum("ij,ij->i", n, p)
    w = np.ones(len(p))
    foe = np.zeros(2)
    for k in range(iterations + 1):
        nw = n * w[:, None]
        a = nw.T @ n
        eig = np.linalg.eigvalsh(a)
        if not eig[0] > min_spread * max(eig[1], 1e-300):
            return nan
        foe = np.linalg.solve(a, nw.T @ offset)
        residual = n @ foe - offset
        if k < iterations:
            w = _robust_weights(residual, tukey=k >= 2)
    rms = math.sqrt(float(np.sum(w * residual**2) / max(float(np.sum(w)), 1e-300)))
    return float(foe[0]), float(foe[1]), rms


def time_to_contact(points: ArrayLike, flows: ArrayLike, foe: tuple[float, float],
                    frame_period: float, *, planar: bool = True, iterations: int = 6,
                    min_distance: float = 2.0) -> float:
    """Time to contact tau [s] (equation 8.10) from a translational flow field and its FOE.

    Towards a surface, a point's flow is radial from the FOE F with speed |p - F| / tau_p
    (equations 8.3 and 8.4: v = (p - F) V_z / P_z, tau_p in frames): each vector gives the
    expansion rate k_p = 1 / tau_p = r / |p - F| of its radial component r = f . (p - F) /
    |p - F|. The rates are combined by least squares on r = |p - F| k (which weights each
    vector by |p - F|^2, the inverse variance of its own rate), reweighted (Huber, then Tukey)
    against outliers. With ``planar`` the rate may vary linearly over the image,
    k = k_F + g . (p - F), as it does for a plane seen at a slant (1 / P_z is linear in the
    image coordinates), and tau is that of the point the camera heads for, frame_period / k_F;
    without, k is one constant (a fronto-parallel surface). Between two frames the fitted tau
    is the time to contact at the instant of the second frame for a constant speed
    (p' - F = (p - F) Z / Z', so k = (Z - Z') / Z').

    ``points``, ``flows``: (N, 2) [px], [px / frame]; ``foe`` (x, y) [px], e.g. from
    :func:`focus_of_expansion`; ``frame_period`` [s]. Vectors within ``min_distance`` [px] of
    the FOE are ignored. Returns tau [s]: positive when approaching, negative when receding
    (a focus of contraction), +inf with no expansion at all, NaN without usable vectors.
    """
    if not frame_period > 0.0:
        raise ValueError(f"frame period must be > 0, got {frame_period}")
    p, f = _as_vectors(points, flows)
    d = p - np.asarray(foe, np.float64).reshape(1, 2)
    dist = np.hypot(d[:, 0], d[:, 1])
    keep = dist >= min_distance
    if not np.isfinite(foe).all() or np.count_nonzero(keep) < (4 if planar else 2):
        return math.nan
    d, dist, f = d[keep], dist[keep], f[keep]
    radial = np.einsum("ij,ij->i", f, d) / dist
    scale = float(np.sqrt(np.mean(dist * dist)))
    design = dist[:, None] * (np.column_stack([np.ones(len(d)), d / scale]) if planar
                              else np.ones((len(d), 1)))
    w = np.ones(len(d))
    theta = np.zeros(design.shape[1])
    for k in range(iterations + 1):
        dw = design * w[:, None]
        theta, *_ = np.linalg.lstsq(dw.T @ design, dw.T @ radial, rcond=None)
        if k < iterations:
            w = _robust_weights(radial - design @ theta, tukey=k >= 2)
            if np.count_nonzero(w > 0) < design.shape[1]:
                return math.nan
    rate = float(theta[0])
    if rate == 0.0:
        return math.inf
    return frame_period / rate


class TauAhead(NamedTuple):
    """What :func:`time_to_contact_ahead` found.

    ``tau`` [s]: the time to contact of the surface ahead at the instant of the newer frame
    (positive approaching, negative receding, +inf with no expansion at all); ``sigma`` [s] its
    standard error (the vectors' scatter and the assumed common flow error; to first order
    ``rate_sigma / rate**2``, so
    only meaningful while it is well below ``|tau|``); ``rate`` [1/s] = 1 / tau, the expansion
    rate, and ``rate_sigma`` [1/s] its standard error (the better behaved of the two when the
    expansion is barely measurable: tau is then huge and of either sign, the rate near zero);
    ``vectors``: how many vectors the robust fit kept; ``status``: :data:`TAU_OK`, else
    :data:`TAU_NO_FOE` or :data:`TAU_FEW_VECTORS`, and every float NaN."""

    tau: float
    sigma: float
    rate: float
    rate_sigma: float
    vectors: int
    status: int


def _no_tau(status: int, vectors: int = 0) -> TauAhead:
    return TauAhead(math.nan, math.nan, math.nan, math.nan, vectors, status)


def flow_near(prev: ArrayLike, next: ArrayLike, centre: tuple[float, float], radius: float,
              window: int = 15, *, stride: int = 1, levels: int = 3, **kwargs: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`lucas_kanade` flow of the region within ``radius`` [px] of ``centre`` (x, y) [px]
    only, e.g. around the focus of expansion against a reference frame several frames back.

    The flow is computed on a crop of both images (the disc plus a margin of ``window`` px, cut
    at multiples of ``stride`` so that its grid points are those of :func:`flow_grid` for the
    whole image); ``window``, ``stride``, ``levels`` and ``kwargs`` as for
    :func:`lucas_kanade`. Returns (points, flows) as :func:`flow_vectors` does for the
    full-flow (:data:`FLOW_FULL`) grid points within ``radius`` of ``centre``: (N, 2) float64
    (x, y) [px] in the whole image and [px per ``prev``-to-``next`` interval]. Empty when the
    disc misses the image or ``centre`` is not finite.
    """
    a, b = np.asarray(prev), np.asarray(next)
    if a.shape != b.shape:
        raise ValueError(f"images differ in shape: {a.shape} and {b.shape}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    empty = np.zeros((0, 2)), np.zeros((0, 2))
    cx, cy = (float(v) for v in centre)
    if not (math.isfinite(cx) and math.isfinite(cy) and radius > 0.0):
        return empty
    rows, cols = a.shape[:2]
    reach = radius + window

    def span(c: float, size: int) -> tuple[int, int]:
        lo = max(0, int(math.floor((c - reach) / stride)) * stride)
        hi = min(size, int(math.ceil((c + reach) / stride)) * stride)
        return lo, hi

    (x0, x1), (y0, y1) = span(cx, cols), span(cy, rows)
    if x1 - x0 < window or y1 - y0 < window:
        return empty
    vx, vy, valid = lucas_kanade(a[y0:y1, x0:x1], b[y0:y1, x0:x1], window, stride=stride,
                                 levels=levels, **kwargs)
    points, flows = flow_vectors(vx, vy, valid, stride)
    points += (x0, y0)
    near = np.hypot(points[:, 0] - cx, points[:, 1] - cy) <= radius
    return points[near], flows[near]


def time_to_contact_ahead(points: ArrayLike, flows: ArrayLike, foe: tuple[float, float],
                          baseline_s: float, radius: float, *, min_vectors: int = 20,
                          min_distance: float = 0.0, iterations: int = 8,
                          correlation: float = 1.0, flow_error_px: float = 0.0) -> TauAhead:
    """Time to contact [s] of the surface ahead, the one the camera heads for (around the FOE).

    Each vector f_i at p_i, r_i = p_i - F from the FOE F, gives its own point's tau_i = |r_i| /
    (f_i . r_i / |r_i|) baselines (Z_i / V_z, equation 8.10): the whole field mixes every
    surface in view, and in a room the floor and the side walls are much nearer than the wall
    ahead. Here only the vectors within ``radius`` [px] of F (and at least ``min_distance``
    from it) count, the flow they see modelled as one expansion f_i = k r_i; k minimises the
    Tukey-biweight sum of the 2-D residuals |f_i - k r_i| (iteratively reweighted from the
    median of the per-vector rates f_i . r_i / |r_i|^2, the scale from the residuals' median),
    so vectors of a nearer surface inside the disc (the floor below a far wall) and
    mismatches, radial or sideways, drop out. The least-squares form weights each vector by
    |r_i|^2, the inverse variance of its own rate for a flow error of constant size. Over a
    disc centred on F and evenly covered with vectors, the linear variation of 1 / Z across a
    slanted plane averages out to first order, so k is the rate of the point at F.

    Baseline: ``points`` are grid points in the older frame and ``flows`` their displacements
    to the newer one, ``baseline_s`` [s] apart (one frame, or several: the flow near the FOE
    is small, |r| / tau per frame, and a longer baseline measures it with the same absolute
    error). For a constant velocity V_z a point at depth Z in the older frame moves to
    p' - F = (p - F) Z / Z', Z' = Z - V_z baseline_s, so f . r / |r|^2 = V_z baseline_s / Z':
    tau = baseline_s / k is the time to contact at the instant of the newer frame, with no
    further correction for the approach during the baseline (taking |r| in the newer frame
    instead would give it at the older one). Under an acceleration a along the heading the
    baseline sees the mean speed, Z' / V_mean: relative error about a baseline_s / (2 V), i.e.
    -baseline_s / (4 tau) braking at the constant deceleration of tau-dot = -1/2 (-1 % for a
    0.2 s baseline at tau = 5 s).

    Uncertainty: the sandwich (heteroscedasticity-robust) standard error of the weighted
    least-squares k at the final weights, times ``correlation`` (the square root of the number
    of vectors that share one independent error: overlapping windows on a grid finer than the
    window make neighbouring errors alike; the flow worker passes window / stride), and in
    quadrature a radial flow error of ``flow_error_px`` [px] common to all the vectors (a bias
    the scatter cannot show: Lucas-Kanade's flow is ~0.025 px long at 0.2 px in the rendered
    room, which makes a one-frame tau of a far wall 10-15 % short; the bias fades to nothing
    beyond ~1 px of flow, so a baseline giving that much at the disc's edge is both accurate
    and honest), divided by the RMS |r| of the kept vectors.

    ``points``, ``flows``: (N, 2) [px], [px per baseline] (NaN rows ignored); ``foe`` (x, y)
    [px]; ``baseline_s`` > 0 [s]; ``radius`` [px]. Returns a :class:`TauAhead`: status
    :data:`TAU_NO_FOE` when ``foe`` is not finite, :data:`TAU_FEW_VECTORS` when fewer than
    ``min_vectors`` vectors lie in the disc or keep a weight.
    """
    if not baseline_s > 0.0:
        raise ValueError(f"baseline must be > 0 s, got {baseline_s}")
    if not radius > 0.0:
        raise ValueError(f"radius must be > 0 px, got {radius}")
    centre = np.asarray(foe, np.float64).reshape(2)
    if not np.isfinite(centre).all():
        return _no_tau(TAU_NO_FOE)
    p, f = _as_vectors(points, flows)
    d = p - centre
    dist2 = np.einsum("ij,ij->i", d, d)
    keep = (dist2 <= radius * radius) & (dist2 >= min_distance * min_distance) & (dist2 > 0.0)
    need = max(int(min_vectors), 2)
    if np.count_nonzero(keep) < need:
        return _no_tau(TAU_FEW_VECTORS, int(np.count_nonzero(keep)))
    d, dist2, f = d[keep], dist2[keep], f[keep]
    radial = np.einsum("ij,ij->i", f, d)                 # f . r  [px^2 per baseline]
    rate = float(np.median(radial / dist2))
    flow_size = float(np.sqrt(np.mean(np.einsum("ij,ij->i", f, f))))
    w = np.ones(len(d))
    for _ in range(iterations):
        e = f - rate * d
        size = np.hypot(e[:, 0], e[:, 1])
        # |e| of an isotropic 2-D normal error of sigma per axis has median 1.1774 sigma; the
        # floor keeps exact (noise-free) fields from dividing by zero.
        scale = max(float(np.median(size)) / 1.1774, 1e-9 * flow_size, 1e-300)
        u = size / (_TUKEY * scale)
        w = np.where(u < 1.0, (1.0 - u * u) ** 2, 0.0)
        if np.count_nonzero(w) < need:
            return _no_tau(TAU_FEW_VECTORS, int(np.count_nonzero(w)))
        rate = float(np.sum(w * radial) / np.sum(w * dist2))
    used = w > 0.0
    e_r = radial - rate * dist2                          # |r| times the radial residual
    info = float(np.sum(w * dist2))
    rate_var = float(np.sum(w * w * e_r * e_r)) / (info * info)
    n = int(np.count_nonzero(used))
    rate_var *= n / max(n - 1, 1) * max(correlation, 1.0) ** 2    # one parameter fitted
    rate_var += flow_error_px**2 * float(np.sum(w)) / info         # / mean |r|^2 (weighted)
    rate_sigma = math.sqrt(rate_var) / baseline_s
    rate_s = rate / baseline_s
    tau = math.inf if rate_s == 0.0 else 1.0 / rate_s
    sigma = math.inf if rate_s == 0.0 else rate_sigma / (rate_s * rate_s)
    return TauAhead(tau, sigma, rate_s, rate_sigma, n, TAU_OK)


def motion_field(points: ArrayLike, depth: ArrayLike, camera_matrix: ArrayLike,
                 rotation: ArrayLike, translation: ArrayLike) -> np.ndarray:
    """Image displacement [px] of scene points under a known camera motion (equation 8.3).

    ``points`` (..., 2) pixel (x, y) in the first image with ``depth`` (...) their z [m] in the
    first camera's frame; ``camera_matrix`` K (3, 3) of a pinhole camera (no distortion);
    ``rotation`` R (3, 3) and ``translation`` t (3,) [m] take first-camera coordinates to the
    second camera's: X2 = R X1 + t. Returns (..., 2) float64: the point's position in the
    second image minus its position in the first; NaN where the depth is not positive and
    finite or the point ends behind the second camera. For a small motion (R ~ I, t = -V dt)
    this is equation 8.3 times dt (scaled by the focal length), plus the rotational terms.
    """
    pts = np.asarray(points, np.float64)
    z = np.asarray(depth, np.float64)
    k = np.asarray(camera_matrix, np.float64)
    r = np.asarray(rotation, np.float64)
    t = np.asarray(translation, np.float64).reshape(3)
    homo = np.stack([pts[..., 0], pts[..., 1], np.ones(pts.shape[:-1])], axis=-1)
    rays = homo @ np.linalg.inv(k).T
    with np.errstate(invalid="ignore"):
        good = np.isfinite(z) & (z > 0)
    x1 = rays * np.where(good, z, np.nan)[..., None]
    x2 = x1 @ r.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        image = x2 @ k.T
        ahead = image[..., 2] > 0
        moved = image[..., :2] / np.where(ahead, image[..., 2], np.nan)[..., None]
    return moved - pts[..., :2]
