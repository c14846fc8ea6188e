"""Colour landmarks (chapter 8.7.2): Swain and Ballard's colour indexing with the chapter's
weighted histogram intersection.

Colour histogram. Each channel of an RGB image is quantised into ``bins`` levels (8 by default:
8 x 8 x 8 = 512 buckets); bucket ``i = (r_q * bins + g_q) * bins + b_q``, where ``c_q =
floor(c * bins / 256)`` for uint8 (``floor(c * bins)`` for float images, 1.0 = white). The
channels are taken in the order the image has them; a model must come from an image in the same
order and scaling.

The chapter's weighted intersection (section 8.7.2, "Landmarks from color histograms"). With
``M_i`` the counts in bucket ``i`` of the model histogram, ``L_i(k, l)`` those of the local
histogram of the window at image position ``(k, l)`` and ``H_i`` those of the whole image::

    I(k, l) = sum_i w_i min(L_i(k, l), M_i),        w_i = M_i / H_i

(``w_i = 0`` where ``H_i = 0``: such a bucket has ``L_i = 0`` anyway). The weights favour the
colours that are specific to the model and rare in the image. The model's counts are first
scaled to the window's pixel count (``sum M_i = w h``), so model and local histogram count the
same number of pixels. Since ``min(L_i, M_i) <= L_i <= H_i``, each term is at most ``M_i`` and
``I <= sum M_i``; the reported score is ``I / sum M_i`` in [0, 1]: 1 when the window holds every
pixel of each model colour that the image has (and the image has no more of it than the model).
Caveat of the formula: a model colour the image holds only in a few stray pixels gets a large
weight, and a window over those pixels scores as if it held that colour's whole share of the
model; colours of the model should be distinctive and not rare in it.

Search. ``L_i`` at every window position comes from one integral image (summed-area table) per
model bucket, four look-ups per position, evaluated on a grid of window positions ``stride``
apart: only the buckets with ``M_i > 0`` can contribute, so the cost is one integral image per
model colour (shared between the models of :func:`find_landmarks`), not a recount per window.
The best positions are local maxima of the score map (non-maximum suppression within half the
window), refined to a fraction of the stride by fitting a V (two lines of equal and opposite
slope) through the neighbouring scores, or the middle of a flat top.

Positions: a :class:`Match` gives the centre of the window in pixels (centres at integer
coordinates, x = column, y = row, rows top-down). Pure numpy / OpenCV, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "Match",
    "bucket_image",
    "find_landmarks",
    "histogram",
    "peaks",
    "score_map",
    "search",
    "weighted_intersection",
    "weights",
]


@dataclass(frozen=True)
class Match:
    """A landmark candidate: window centre ``(x, y)`` [px] and its score in [0, 1]."""

    x: float
    y: float
    score: float


def _quantise_lut(bins: int) -> np.ndarray:
    return ((np.arange(256, dtype=np.int32) * bins) >> 8).astype(np.uint16)


def bucket_image(image: np.ndarray, bins: int = 8) -> np.ndarray:
    """Bucket index (rows, cols) uint16 of every pixel of an RGB ``image`` (uint8, or float
    with 1.0 = white): ``(r_q * bins + g_q) * bins + b_q``."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"colour indexing needs an RGB image (rows, cols, 3), got {img.shape}")
    if not 2 <= bins <= 40:
        raise ValueError(f"bins must be in [2, 40], got {bins}")
    if img.dtype == np.uint8:
        if bins & (bins - 1) == 0:                     # a power of two: shifts
            shift = 8 - int(math.log2(bins))
            q = img >> np.uint8(shift)
            bits = int(math.log2(bins))
            out = q[..., 0].astype(np.uint16) << np.uint16(2 * bits)
            out |= q[..., 1].astype(np.uint16) << np.uint16(bits)
            out |= q[..., 2]
            return out
        q = _quantise_lut(bins)[img]
    else:
        f = np.clip(np.asarray(img, dtype=np.float32) * bins, 0.0, bins - 1)
        q = f.astype(np.uint16)
    return (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]


def histogram(image: np.ndarray, bins: int = 8) -> np.ndarray:
    """Colour histogram of an RGB image: float64 counts, ``bins**3`` buckets (see the module
    docstring for the bucket order)."""
    return np.bincount(bucket_image(image, bins).ravel(), minlength=bins ** 3).astype(
        np.float64)


def weights(model_hist: np.ndarray, image_hist: np.ndarray) -> np.ndarray:
    """The chapter's weights ``w_i = M_i / H_i`` (0 where ``H_i = 0``)."""
    m = np.asarray(model_hist, dtype=np.float64)
    h = np.asarray(image_hist, dtype=np.float64)
    out = np.zeros_like(m)
    np.divide(m, h, out=out, where=h > 0)
    return out


def weighted_intersection(local_hist: np.ndarray, model_hist: np.ndarray,
                          image_hist: np.ndarray) -> float:
    """``I = sum_i (M_i / H_i) min(L_i, M_i)`` for one local histogram (counts as given, no
    scaling): the reference the search reproduces window by window."""
    m = np.asarray(model_hist, dtype=np.float64)
    return float(np.sum(weights(m, image_hist) * np.minimum(local_hist, m)))


class _Integrals:
    """Integral images of the indicator of single buckets of one bucket image, on demand."""

    def __init__(self, buckets: np.ndarray) -> None:
        self.buckets = buckets
        self._cache: dict[int, np.ndarray] = {}

    def __call__(self, bucket: int) -> np.ndarray:
        s = self._cache.get(bucket)
        if s is None:
            mask = cv2.compare(self.buckets, int(bucket), cv2.CMP_EQ)   # 255 = in bucket
            s = cv2.integral(cv2.bitwise_and(mask, 1), sdepth=cv2.CV_32S)
            self._cache[bucket] = s
        return s


def _window(window: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int]:
    w, h = (int(n) for n in window)
    if not (1 <= w <= shape[1] and 1 <= h <= shape[0]):
        raise ValueError(f"window {window} must fit the image {shape[1]} x {shape[0]}")
    return w, h


def _score_map(integral: _Integrals, image_hist: np.ndarray, model_hist: np.ndarray,
               window: tuple[int, int], stride: int, shape: tuple[int, int]) -> np.ndarray:
    rows, cols = shape
    w, h = window
    m = np.asarray(model_hist, dtype=np.float64)
    if m.shape != image_hist.shape:
        raise ValueError(f"model histogram has {m.size} buckets, the image {image_hist.size}")
    total = m.sum()
    ny = (rows - h) // stride + 1
    nx = (cols - w) // stride + 1
    out = np.zeros((ny, nx), np.float32)
    if not total > 0:
        return out
    m = m * (w * h / total)
    wts = weights(m, image_hist)
    ys, xs = slice(0, (ny - 1) * stride + 1, stride), slice(0, (nx - 1) * stride + 1, stride)
    ye, xe = slice(h, h + (ny - 1) * stride + 1, stride), slice(w, w + (nx - 1) * stride + 1,
                                                                stride)
    for b in np.flatnonzero(wts > 0):
        s = integral(int(b))
        local = (s[ye, xe] - s[ys, xe] - s[ye, xs] + s[ys, xs]).astype(np.float32)   # L_b
        np.minimum(local, np.float32(m[b]), out=local)
        local *= np.float32(wts[b] / (w * h))
        out += local
    return out


def score_map(image: np.ndarray, model_hist: np.ndarray, window: tuple[int, int],
              stride: int = 2, bins: int = 8) -> np.ndarray:
    """Scores ``I / sum M_i`` (module docstring) of the windows of ``window = (w, h)`` pixels
    whose top-left corners are ``(x, y) = (j stride, i stride)``: float32 (i, j)."""
    buckets = bucket_image(image, bins)
    w, h = _window(window, buckets.shape)
    hist = np.bincount(buckets.ravel(), minlength=bins ** 3).astype(np.float64)
    return _score_map(_Integrals(buckets), hist, model_hist, (w, h), max(int(stride), 1),
                      buckets.shape)


def _refine(scores: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Sub-grid offsets (di, dj) of the peak at (i, j): the equiangular (V) fit through the
    neighbours (exact for the triangular profile of a window sliding across a patch), or the
    middle of a flat top."""
    out = []
    for axis in (0, 1):
        line = scores[:, j] if axis == 0 else scores[i, :]
        k = i if axis == 0 else j
        c = float(line[k])
        lo, hi = k, k
        while lo > 0 and line[lo - 1] >= c:
            lo -= 1
        while hi < len(line) - 1 and line[hi + 1] >= c:
            hi += 1
        if hi > lo:                                     # flat top: its middle
            out.append((lo + hi) / 2.0 - k)
            continue
        left = float(line[k - 1]) if k > 0 else c
        right = float(line[k + 1]) if k < len(line) - 1 else c
        drop = c - min(left, right)
        out.append(0.0 if drop <= 0 else float(np.clip(0.5 * (right - left) / drop,
                                                       -0.5, 0.5)))
    return out[0], out[1]


def peaks(scores: np.ndarray, window: tuple[int, int], stride: int, top_k: int,
          min_score: float, radius_px: float | None = None) -> list[Match]:
    """The ``top_k`` best local maxima of a :func:`score_map` at least ``min_score``, none
    within ``radius_px`` (default: half the smaller window side) of a better one, as window
    centres in pixels."""
    if scores.size == 0 or top_k <= 0:
        return []
    w, h = window
    radius = 0.5 * min(w, h) if radius_px is None else float(radius_px)
    r = max(int(radius // stride), 1)
    kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    local = scores >= cv2.dilate(scores, kernel)
    cand = np.flatnonzero(local & (scores >= min_score) & (scores > 0))
    cand = cand[np.argsort(-scores.ravel()[cand], kind="stable")]
    found: list[Match] = []
    for flat in cand:
        i, j = divmod(int(flat), scores.shape[1])
        di, dj = _refine(scores, i, j)
        x = (j + dj) * stride + (w - 1) / 2.0
        y = (i + di) * stride + (h - 1) / 2.0
        if any(math.hypot(x - m.x, y - m.y) < radius for m in found):
            continue
        found.append(Match(x, y, float(scores[i, j])))
        if len(found) >= top_k:
            break
    return found


def search(image: np.ndarray, model_hist: np.ndarray, window: tuple[int, int],
           stride: int = 2, top_k: int = 3, min_score: float = 0.0, bins: int = 8
           ) -> list[Match]:
    """The best matching windows of ``window = (w, h)`` pixels for ``model_hist`` in an RGB
    ``image``, best first: at most ``top_k`` local maxima of the score (module docstring) at
    least ``min_score``, positions refined below the ``stride``."""
    return find_landmarks(image, {"_": (model_hist, window)}, stride, top_k, min_score,
                          bins)["_"]


def find_landmarks(image: np.ndarray,
                   models: Mapping[str, tuple[np.ndarray, tuple[int, int]]],
                   stride: int = 2, top_k: int = 1, min_score: float = 0.0, bins: int = 8
                   ) -> dict[str, list[Match]]:
    """:func:`search` for several landmarks in one image, ``models`` = name -> (model
    histogram, window (w, h)); the bucket image, the image histogram and the per-bucket
    integral images are computed once and shared."""
    buckets = bucket_image(image, bins)
    hist = np.bincount(buckets.ravel(), minlength=bins ** 3).astype(np.float64)
    integral = _Integrals(buckets)
    stride = max(int(stride), 1)
    out: dict[str, list[Match]] = {}
    for name, (model_hist, window) in models.items():
        w, h = _window(window, buckets.shape)
        scores = _score_map(integral, hist, model_hist, (w, h), stride, buckets.shape)
        out[name] = peaks(scores, (w, h), stride, top_k, min_score)
    return out
