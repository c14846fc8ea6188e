"""Stereo depth (chapter 8.9): normalised correlation along epipolar lines, dynamic programming
through the matching space with occlusion jumps, a left-right check; depth and its error.

Conventions. ``left`` and ``right`` are a rectified pair of grey images (rows, cols), uint8 or
float, rows top-down, pixel centres at integer coordinates (OpenCV/ROS); corresponding points
lie on the same row (the epipolar line, figure 8.17b). The left image is the reference:
disparity ``d`` [px] at left pixel (row, x) says its match in the right image is at
(row, x - d), so ``d >= 0`` for points in front of a parallel pair whose right camera sits at
+x of the left one (camera frame: x right, y down, z forward). Disparity maps are float32
(rows, cols), NaN where no match is trusted. Depth Z [m] is the camera-frame z (along the
optical axis, not the range): ``Z = f B / d`` for a focal length f [px] and a baseline B [m],
with the error ``dZ = Z^2 / (f B) * dd`` of a disparity error dd [px] (section 8.9.1).

Matching (8.9.2), :func:`disparity`:

* Cost: the zero-mean normalised cross-correlation C of equation 8.2 over a square ``window``
  (window means and standard deviations from box filters, the cross term one box filter per
  disparity, all columns and rows at once); matching left pixel x with right pixel x - d costs
  ``|1 - C| = 1 - C`` in [0, 2]. A window whose standard deviation is below ``min_texture``
  [grey levels] has no usable correlation: C = 0 at every disparity, and the result is NaN.
  Windows cut by the image border (the left window beyond the right edge, the right window
  beyond the left edge) also get C = 0.
* Dynamic programming along each row through the matching space (figure 8.19): a monotone path
  from the start to the end of the two epipolar lines; each step matches the next left pixel
  with the next right pixel (cost 1 - C) or skips a left pixel (occluded in the right image:
  the disparity grows by one) or a right pixel (occluded in the left image: the disparity
  shrinks by one), each skip costing ``occlusion_cost`` (figure 8.20). Monotone paths are the
  ordering constraint, runs of skips the occlusion jumps. A path may start and end anywhere on
  the borders of the matching space (pixels beyond the other camera's view are skipped free).
  The exact minimum of the summed cost is found in cyclopean coordinates (x_left + x_right),
  vectorised over all rows at once, and read back along the path; skipped left pixels are NaN.
* A single skipped left pixel between matches one disparity apart (the staircase a slanted
  surface leaves in a one-pixel-per-step path) takes the cheaper of the two disparities.
* Sub-pixel: the vertex of the parabola through the cost at the path's disparity and its two
  neighbours.
* Left-right check: the right-to-left disparities are read off the same path (the objective is
  symmetric in the two images, so a right-referenced dynamic programming returns the same
  path) and refined from the right image's side (the left window moving against the fixed
  right one); left pixels whose right-image match at round(x - dL) holds a disparity more than
  ``lr_tolerance`` [px] away are NaN (:func:`left_right_check`).
* Depth edges: a window that straddles a depth edge matches partly on either side and can
  misplace the edge by up to half a window (foreground fattening): ``edge_margin`` pixels on the
  near (larger-disparity) side of every jump of >= 1.5 px between valid neighbours in a row,
  and the first pixel on the far side, are NaN.

Pure functions of their arguments. Scratch arrays (the cost volume and the path choices) are
kept per thread between calls, since first-touching ~200 MB of fresh memory per 768 x 576
pair costs more than the matching; ``workers > 1`` uses a lasting pool of threads.
"""

from __future__ import annotations

import math
import threading
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "correlation",
    "depth",
    "depth_error",
    "disparity",
    "left_right_check",
]

_INF = np.float32(np.inf)
# A disparity jump at least this large [px] between neighbours in a row is a depth edge.
_EDGE_JUMP_PX = 1.5
# Bytes of one per-disparity array of a column chunk of the correlation.
_CHUNK_BYTES = 160 * 1024
# Rows per strip below which splitting the image across workers is not worth it.
_MIN_STRIP_ROWS = 16

_SCRATCH = threading.local()


def _scratch(name: str, shape: tuple[int, ...], dtype: type, tag: object = None
             ) -> tuple[np.ndarray, bool]:
    """A per-thread scratch array kept between calls, and whether it is new (or was last used
    with another ``tag``). The cost volume and path choices of a 768 x 576 pair are ~200 MB:
    first-touching that much fresh memory on every call costs more than the matching."""
    store = _SCRATCH.__dict__.setdefault("arrays", {})
    entry = store.get(name)
    if entry is not None and entry[0].shape == shape and entry[0].dtype == dtype:
        fresh = entry[1] != tag
        store[name] = (entry[0], tag)
        return entry[0], fresh
    store.pop(name, None)
    a = np.empty(shape, dtype)
    store[name] = (a, tag)
    return a, True


def _as_grey(image: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D grey image, got shape {a.shape}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer)
                               or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"{name} must be integer or float, got {a.dtype}")
    return a.astype(np.float32)


def _check(left: ArrayLike, right: ArrayLike, max_disparity: int, window: int
           ) -> tuple[np.ndarray, np.ndarray]:
    lt = _as_grey(left, "left")
    rt = _as_grey(right, "right")
    if lt.shape != rt.shape:
        raise ValueError(f"left {lt.shape} and right {rt.shape} differ in shape")
    if int(window) != window or window < 3 or window % 2 == 0:
        raise ValueError(f"window must be an odd integer >= 3, got {window}")
    if lt.shape[0] < window or lt.shape[1] < window:
        raise ValueError(f"images {lt.shape} are smaller than the window {window}")
    if int(max_disparity) != max_disparity or not 1 <= max_disparity < lt.shape[1]:
        raise ValueError(f"max_disparity must be an integer in [1, cols), got {max_disparity}")
    if not (np.isfinite(lt).all() and np.isfinite(rt).all()):
        raise ValueError("images must be finite")
    return lt, rt


def _window_stats(img_t: np.ndarray, window: int, min_texture: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window mean, standard deviation, and 1/std (0 where std < ``min_texture``)."""
    k = (window, window)
    mu = cv2.boxFilter(img_t, -1, k, borderType=cv2.BORDER_REFLECT)
    sq = cv2.boxFilter(img_t * img_t, -1, k, borderType=cv2.BORDER_REFLECT)
    sigma = np.sqrt(np.maximum(sq - mu * mu, 0.0))
    textured = sigma >= max(min_texture, 1e-6)
    inv = np.zeros_like(sigma)
    np.divide(1.0, sigma, out=inv, where=textured)
    return mu, sigma, inv


def _costs(lt: np.ndarray, rt: np.ndarray, keep: slice, max_disparity: int, window: int,
           min_texture: float) -> tuple[np.ndarray, np.ndarray]:
    """Negated correlations -C of the image rows ``keep`` (the match cost 1 - C less its
    constant 1), in the sheared layout the dynamic programming reads (the rows beyond
    ``keep`` only feed the windows). Flat windows and windows cut by the border have C = 0.

    Returns (S, sigma_left): S float32 (2, cols + 2, n + 2, rows kept), n = max_disparity
    // 2 + 1, with ``S[d % 2, 1 + x - d // 2, 1 + d // 2, row]`` the cost of left (row, x) at
    disparity d; inf where x < d, x >= cols, and in the one-entry pads around the columns and
    disparities (so neighbours of any node can be read without bounds checks). sigma_left
    (cols, rows kept): the left window standard deviations.
    """
    L = np.ascontiguousarray(lt.T)          # (cols, rows): a disparity shifts whole rows
    R = np.ascontiguousarray(rt.T)
    W = L.shape[0]
    D = max_disparity
    n = D // 2 + 1
    h = window // 2
    muL, sL, aL = _window_stats(L, window, min_texture)
    muR, _, aR = _window_stats(R, window, min_texture)
    bL = muL * aL                            # C = aL aR cross - bL bR (cross: window mean of
    bR = muR * aR                            # L R), so -C = bL bR + (-aL) aR cross
    nL, bL = -aL[:, keep], bL[:, keep]
    Hk = nL.shape[1]
    padded, fresh = _scratch("costs", (2, W + 2, n + 2, Hk), np.float32, tag=D)
    if fresh:                                # inf where no match can be, fixed by shape and D:
        padded.fill(_INF)                    # the cost writes below never touch it
    S = padded[:, 1: W + 1, 1: n + 1]
    aR, bR = aR[:, keep], bR[:, keep]
    # Columns in chunks whose per-disparity arrays stay in the core's cache.
    chunk = max(16, _CHUNK_BYTES // (4 * L.shape[1]))
    prod = np.empty((chunk + 2 * h, L.shape[1]), np.float32)
    cross = np.empty((chunk + 2 * h, L.shape[1]), np.float32)
    aa = np.empty((chunk, Hk), np.float32)
    ksize = (window, window)
    for x0 in range(0, W, chunk):
        x1 = min(x0 + chunk, W)
        for d in range(min(D, x1 - 1) + 1):
            p, k = d & 1, d >> 1
            lo, hi = max(x0 - h, d), min(x1 + h, W)   # products the windows need
            xs = max(x0, d)                            # first column with a right pixel
            n_in, n_out = hi - lo, x1 - xs
            cv2.multiply(L[lo:hi], R[lo - d: hi - d], dst=prod[:n_in])
            cv2.boxFilter(prod[:n_in], -1, ksize, dst=cross[:n_in],
                          borderType=cv2.BORDER_REFLECT)
            out = S[p, xs - k: x1 - k, k]              # (n_out, Hk) view
            cv2.multiply(bL[xs:x1], bR[xs - d: x1 - d], dst=out)
            cv2.multiply(nL[xs:x1], aR[xs - d: x1 - d], dst=aa[:n_out])
            cv2.accumulateProduct(aa[:n_out], cross[xs - lo: x1 - lo, keep], out)
            out[: max(d + h - xs, 0)] = 0.0            # right window beyond the left border
            out[max(W - h - xs, 0):] = 0.0             # left window beyond the right border
    return padded, sL[:, keep]


def correlation(left: ArrayLike, right: ArrayLike, max_disparity: int, window: int = 5,
                min_texture: float = 2.0) -> np.ndarray:
    """The normalised correlation C of equation 8.2 that :func:`disparity` matches with:
    float32 (max_disparity + 1, rows, cols), ``C[d, row, x]`` between the left window at
    (row, x) and the right window at (row, x - d); NaN where x < d; 0 where a window is flat
    (std < ``min_texture``) or cut by the image border (the left window beyond the right
    edge, the right window beyond the left edge)."""
    lt, rt = _check(left, right, max_disparity, window)
    H, W = lt.shape
    padded, _ = _costs(lt, rt, slice(None), max_disparity, window, min_texture)
    S = padded[:, 1: W + 1, 1: max_disparity // 2 + 2]
    out = np.full((max_disparity + 1, H, W), np.nan, np.float32)
    for d in range(max_disparity + 1):
        p, k = d & 1, d >> 1
        out[d, :, d:] = -S[p, d - k: W - k, k].T
    return out


def _dynamic_programming(S: np.ndarray, max_disparity: int, occ: float
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Minimum-cost paths through the matching space of every row at once.

    Nodes are grid points (i, j) = (left pixels, right pixels consumed), in cyclopean
    coordinates t = i + j and d = i - j; a match steps t by 2 at constant d, a skipped left
    (right) pixel steps t by 1 and d by +1 (-1). Values are kept as ``cost - t / 2``: a
    match then adds S = -C, a skip ``occ - 1/2`` (nothing at the default 0.5). Paths start
    free at any (i, 0). Returns
    the per-node choices ``match`` and ``skip_left`` (bool (2W + 1, n, rows): arrived by a
    match; else by a left skip; else by a right skip) and the path costs ``end`` (W + 1,
    rows) of the nodes (W, j).
    """
    W, n, H = S.shape[1] - 2, S.shape[2] - 2, S.shape[3]
    D = max_disparity
    sizes = (D // 2 + 1, (D + 1) // 2)       # states of even and odd d
    T = 2 * W
    match, _ = _scratch("match", (T + 1, n, H), bool)
    skip_left, _ = _scratch("skip_left", (T + 1, n, H), bool)
    match[0] = False                          # the read-out rests at (0, 0)
    skip_left[0] = False
    end = np.full((W + 1, H), _INF, np.float32)
    # Node values of the last two t, padded by one inf entry either side in d.
    vals = [np.full((n + 2, H), _INF, np.float32) for _ in range(2)]
    spare = np.full((n + 2, H), _INF, np.float32)
    vals[0][1] = 0.0                          # t = 0, d = 0
    hv = np.empty((n, H), np.float32)
    diag = np.empty((n, H), np.float32)
    skip = np.float32(occ - 0.5)
    half = np.float32(0.5)
    for t in range(1, T + 1):
        p = t & 1
        m = sizes[p]
        older, prev = vals[p], vals[1 - p]    # t - 2 (same parity), t - 1
        first = prev[p: p + m]                # d - 1
        second = prev[p + 1: p + 1 + m]       # d + 1
        np.minimum(first, second, out=hv[:m])
        np.less_equal(first, second, out=skip_left[t, :m])
        if skip:
            hv[:m] += skip
        np.add(older[1: 1 + m], S[p, (t + p) // 2, 1: 1 + m], out=diag[:m])
        np.less_equal(diag[:m], hv[:m], out=match[t, :m])
        new = spare                           # held t - 3: reset its tail
        new[1 + m:] = _INF
        np.minimum(diag[:m], hv[:m], out=new[1: 1 + m])
        if t <= D:                            # free start at (i = t, j = 0): a left skip
            new[1 + t // 2] = -half * t       # back to (0, 0) in the read-out
            match[t, t // 2] = False
            skip_left[t, t // 2] = True
        if t >= W and T - t <= D:             # node (i = W, j = t - W)
            np.add(new[1 + (T - t) // 2], half * t, out=end[t - W])
        spare = older
        vals[p] = new
    return match, skip_left, end


# Read-out moves by code = match + 2 skip_left + 4 active: steps of t and d back along the path.
_DT = np.array([0, 0, 0, 0, 1, 2, 1, 2], np.int64)
_DD = np.array([0, 0, 0, 0, 1, 0, -1, 0], np.int64)


def _backtrack(match: np.ndarray, skip_left: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Integer disparity of every left pixel on the rows' best paths, transposed: int64
    (cols, rows), -1 where the path skips the pixel."""
    T1, n, H = match.shape
    W = (T1 - 1) // 2
    out = np.full((W + 1) * H, -1, np.int64)  # row 0 is a sink for the node (0, 0)
    j = np.argmin(end, axis=0)
    t = (W + j).astype(np.int64)
    d = (W - j).astype(np.int64)
    rows = np.arange(H, dtype=np.int64)
    nH = n * H
    mflat = match.reshape(-1).view(np.uint8)
    sflat = skip_left.reshape(-1).view(np.uint8)
    for _ in range(T1):
        active = t > 0
        if not active.any():
            break
        idx = t * nH
        idx += (d >> 1) * H
        idx += rows
        is_match = mflat.take(idx)
        code = is_match + 2 * sflat.take(idx) + 4 * active.view(np.uint8)
        np.put(out, ((t + d) >> 1) * H + rows, np.where(is_match, d, -1))
        t -= _DT.take(code)
        d += _DD.take(code)
    return out.reshape(W + 1, H)[1:]


def _fill_steps(steps: np.ndarray, S: np.ndarray) -> None:
    """Single skipped left pixels between matches at d and d + 1 (the staircase a slanted
    surface leaves) take the cheaper of the two, in place (transposed (cols, rows))."""
    a, b, c = steps[:-2], steps[1:-1], steps[2:]
    x, r = np.nonzero((b < 0) & (a >= 0) & (c == a + 1))
    if x.size == 0:
        return
    d0 = a[x, r]
    x += 1
    flat = S.reshape(-1)
    lower = (flat.take(_index(S, x, d0, r)) <= flat.take(_index(S, x, d0 + 1, r))) | (x < d0 + 1)
    steps[x, r] = np.where(lower, d0, d0 + 1)


def _index(S: np.ndarray, x: np.ndarray, d: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Flat indices into the padded costs S of left columns ``x``, disparities ``d`` (-2 ..
    max_disparity + 2), rows ``r``."""
    _, W2, n2, H = S.shape
    k = d >> 1
    return (((d & 1) * W2 + x - k + 1) * n2 + k + 1) * H + r


def _offsets(S: np.ndarray, dx: int, dd: int) -> tuple[int, int]:
    """Flat index steps from (x, d) to (x + dx, d + dd) in S, for even and for odd d."""
    _, W2, n2, H = S.shape
    steps = []
    for p in (0, 1):
        dk = (p + dd) >> 1
        steps.append((((p + dd) & 1) - p) * W2 * n2 * H + (dx - dk) * n2 * H + dk * H)
    return steps[0], steps[1]


def _vertex(cm: np.ndarray, c0: np.ndarray, cp: np.ndarray) -> np.ndarray:
    """Offset in [-0.5, 0.5] of the parabola's vertex through (-1, cm), (0, c0), (1, cp)."""
    with np.errstate(invalid="ignore"):
        den = cm - 2.0 * c0 + cp
        num = cm - cp
        good = np.isfinite(den) & (den > 0)
    off = np.zeros(den.shape, np.float32)
    np.divide(num, 2.0 * den, out=off, where=good)
    return np.clip(off, -0.5, 0.5)


def _refine(S: np.ndarray, idx0: np.ndarray, d: np.ndarray, c0: np.ndarray, parity: int,
            right_side: bool) -> np.ndarray:
    """Sub-pixel disparities: the vertex of the parabola through the costs at d - 1, d, d + 1
    of left pixels at flat cost indices ``idx0`` with integer disparities ``d`` (all of one
    ``parity``) and costs ``c0``; ``right_side``: of their right pixels x - d, the left window
    moving against the fixed right one."""
    flat = S.reshape(-1)

    def cost(delta: int) -> np.ndarray:
        step = _offsets(S, delta if right_side else 0, delta)[parity]
        return flat.take(idx0 + step)

    return (d + _vertex(cost(-1), c0, cost(1))).astype(np.float32)


def _left_right_t(d_left: np.ndarray, d_right: np.ndarray, tolerance: float) -> np.ndarray:
    """:func:`left_right_check` on transposed (cols, rows) maps."""
    W, H = d_left.shape
    with np.errstate(invalid="ignore"):
        xr = np.rint(np.arange(W, dtype=np.float32)[:, None] - d_left)
        inside = np.isfinite(xr) & (xr >= 0) & (xr < W)
        xi = np.where(inside, xr, 0).astype(np.intp)
        back = d_right.reshape(-1).take(xi * H + np.arange(H))
        keep = inside & (np.abs(back - d_left) <= tolerance)
    return np.where(keep, d_left, np.float32(np.nan))


def left_right_check(d_left: ArrayLike, d_right: ArrayLike, tolerance: float = 1.0
                     ) -> np.ndarray:
    """``d_left`` with NaN where the right image disagrees: left pixel x keeps its disparity
    dL only if the right map at column round(x - dL) holds a disparity within ``tolerance``
    [px] of dL. ``d_right`` is indexed by right-image pixel with the same sign convention
    (its match in the left image is at x_right + dR). Float32 (rows, cols), NaN = none."""
    dl = np.asarray(d_left, np.float32)
    dr = np.asarray(d_right, np.float32)
    if dl.shape != dr.shape or dl.ndim != 2:
        raise ValueError(f"maps must be 2-D and of one shape, got {dl.shape} and {dr.shape}")
    return np.ascontiguousarray(
        _left_right_t(np.ascontiguousarray(dl.T), np.ascontiguousarray(dr.T), tolerance).T)


def _edge_mask_t(disp: np.ndarray, margin: int) -> np.ndarray:
    """Transposed (cols, rows): pixels within ``margin`` columns on the near (larger
    disparity) side of a depth edge, and the far side's first pixel. An edge is a jump of at
    least :data:`_EDGE_JUMP_PX` between consecutive valid pixels of a row (NaN gaps, such as
    an occluded band, are stepped over)."""
    W, H = disp.shape
    mask = np.zeros((W, H), bool)
    if margin <= 0:
        return mask
    valid = np.isfinite(disp)
    last = np.maximum.accumulate(np.where(valid, np.arange(W)[:, None], -1), axis=0)
    prev = np.full((W, H), -1, np.intp)
    prev[1:] = last[:-1]                      # the last valid column before x
    has_prev = valid & (prev >= 0)
    before = disp.reshape(-1).take(np.maximum(prev, 0) * H + np.arange(H))
    with np.errstate(invalid="ignore"):
        step = np.where(has_prev, disp - before, 0.0)
    rise_x, rise_r = np.nonzero(step >= _EDGE_JUMP_PX)   # near side from x on
    fall_x, fall_r = np.nonzero(step <= -_EDGE_JUMP_PX)  # near side up to prev[x]
    fall_end = prev[fall_x, fall_r]
    for k in range(margin):
        mask[np.minimum(rise_x + k, W - 1), rise_r] = True
        mask[np.maximum(fall_end - k, 0), fall_r] = True
    mask[prev[rise_x, rise_r], rise_r] = True            # far side, first pixel
    mask[fall_x, fall_r] = True
    return mask & valid


def _disparity_rows(lt: np.ndarray, rt: np.ndarray, r0: int, r1: int, max_disparity: int,
                    window: int, occlusion_cost: float, min_texture: float,
                    lr_tolerance: float, edge_margin: int) -> np.ndarray:
    """:func:`disparity` of the rows r0 .. r1 - 1, transposed (cols, r1 - r0)."""
    H, W = lt.shape
    h = window // 2
    a0, a1 = max(r0 - h, 0), min(r1 + h, H)
    keep = slice(r0 - a0, r1 - a0)
    S, sigma = _costs(lt[a0:a1], rt[a0:a1], keep, max_disparity, window, min_texture)
    match, skip_left, end = _dynamic_programming(S, max_disparity, occlusion_cost)
    steps = _backtrack(match, skip_left, end)
    _fill_steps(steps, S)
    Hk = r1 - r0
    d_left = np.full((W, Hk), np.nan, np.float32)
    d_right = np.full((W, Hk), np.nan, np.float32)
    every = steps.reshape(-1)
    cut = []
    for parity in (0, 1):                     # neighbours' index steps depend on d's parity
        flat = np.flatnonzero((every >= 0) & ((every & 1) == parity))
        x, r = np.divmod(flat, Hk)
        d = every[flat]
        idx0 = _index(S, x, d, r)
        c0 = S.reshape(-1).take(idx0)
        d_left.reshape(-1)[flat] = _refine(S, idx0, d, c0, parity, right_side=False)
        d_right.reshape(-1)[flat - d * Hk] = _refine(S, idx0, d, c0, parity, right_side=True)
        cut.append(flat[x - d < h])           # right window cut by the left border
    out = _left_right_t(d_left, d_right, lr_tolerance)
    out[sigma < min_texture] = np.nan         # flat left window
    out[W - h:] = np.nan                      # left window cut by the right border
    out.reshape(-1)[np.concatenate(cut)] = np.nan
    out[_edge_mask_t(out, edge_margin)] = np.nan
    return out


_POOL_LOCK = threading.Lock()
_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(workers: int) -> ThreadPoolExecutor:
    """A lasting pool of ``workers`` threads (their scratch arrays last with them)."""
    with _POOL_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = ThreadPoolExecutor(workers, "stereo")
        return pool


def disparity(left: ArrayLike, right: ArrayLike, max_disparity: int, window: int = 5,
              occlusion_cost: float = 0.5, min_texture: float = 2.0,
              lr_tolerance: float = 1.0, edge_margin: int = 2, workers: int = 1
              ) -> np.ndarray:
    """Disparity [px] of a rectified grey pair, left image as reference (module docstring).

    ``max_disparity``: the largest disparity searched [px] (0 .. max_disparity inclusive).
    ``window``: odd side of the square correlation window [px]. ``occlusion_cost``: the cost
    of each skipped (occluded) pixel against a match's 1 - C in [0, 2]. ``min_texture``: the
    least window standard deviation [grey levels of the input] that correlates (2.0 suits
    8-bit images; scale it for float images in other units). ``lr_tolerance`` [px]: the
    left-right check (inf: none). ``edge_margin`` [px]: pixels NaN on the near side of depth
    edges (and one on the far side; 0: none). ``workers``: threads, each matching a band of
    rows (the result does not depend on it; it helps only where cores are free).

    Returns float32 (rows, cols), NaN where no match is trusted: occluded or beyond the right
    image, flat windows, the last window // 2 columns, a failed left-right check, edge
    margins.
    """
    lt, rt = _check(left, right, max_disparity, window)
    if not (math.isfinite(occlusion_cost) and occlusion_cost > 0):
        raise ValueError(f"occlusion_cost must be > 0, got {occlusion_cost}")
    if not (math.isfinite(min_texture) and min_texture >= 0):
        raise ValueError(f"min_texture must be >= 0, got {min_texture}")
    if not lr_tolerance >= 0:
        raise ValueError(f"lr_tolerance must be >= 0 (inf: no check), got {lr_tolerance}")
    if int(edge_margin) != edge_margin or edge_margin < 0:
        raise ValueError(f"edge_margin must be an integer >= 0, got {edge_margin}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers}")
    H = lt.shape[0]
    bands = max(1, min(int(workers), H // _MIN_STRIP_ROWS))
    bounds = [round(H * i / bands) for i in range(bands + 1)]
    args = (max_disparity, int(window), float(occlusion_cost), float(min_texture),
            float(lr_tolerance), int(edge_margin))
    if bands == 1:
        parts = [_disparity_rows(lt, rt, 0, H, *args)]
    else:
        parts = list(_pool(bands).map(
            lambda i: _disparity_rows(lt, rt, bounds[i], bounds[i + 1], *args), range(bands)))
    return np.ascontiguousarray(np.concatenate(parts, axis=1).T)


def depth(disparity_px: ArrayLike, focal_px: float, baseline_m: float) -> np.ndarray:
    """Depth Z = f B / d [m] (section 8.9.1) of disparities [px] for a focal length
    ``focal_px`` [px] and a baseline ``baseline_m`` [m]: float32 of the input's shape, NaN
    where the disparity is NaN or <= 0 (a point at infinity or behind)."""
    if not (math.isfinite(focal_px) and focal_px > 0):
        raise ValueError(f"focal_px must be > 0, got {focal_px}")
    if not (math.isfinite(baseline_m) and baseline_m > 0):
        raise ValueError(f"baseline_m must be > 0, got {baseline_m}")
    d = np.asarray(disparity_px, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, focal_px * baseline_m / d, np.nan)
    return z.astype(np.float32)


def depth_error(depth_m: ArrayLike, focal_px: float, baseline_m: float,
                pixel_error: float = 0.5) -> np.ndarray:
    """Depth uncertainty [m] of depths ``depth_m`` [m] for a disparity error of
    ``pixel_error`` [px] (section 8.9.1): dZ = Z^2 / (f B) * pixel_error, the first-order
    change of Z = f B / d (the chapter's 2 dx f B / d^2 for a location error dx in each image
    is ``pixel_error = 2 dx``). It grows with the square of the depth. Float32, NaN where the
    depth is NaN or <= 0."""
    if not (math.isfinite(focal_px) and focal_px > 0):
        raise ValueError(f"focal_px must be > 0, got {focal_px}")
    if not (math.isfinite(baseline_m) and baseline_m > 0):
        raise ValueError(f"baseline_m must be > 0, got {baseline_m}")
    if not (math.isfinite(pixel_error) and pixel_error >= 0):
        raise ValueError(f"pixel_error must be >= 0, got {pixel_error}")
    z = np.asarray(depth_m, np.float64)
    with np.errstate(invalid="ignore"):
        err = np.where(z > 0, z * z / (focal_px * baseline_m) * pixel_error, np.nan)
    return err.astype(np.float32)
