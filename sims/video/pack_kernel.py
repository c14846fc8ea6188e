"""The compiled pass of the fast path's colour output (:func:`sims.video.fastpath.
sites_to_yuyv`): a line of photo sites sampled at the grabber's instants and packed as YUYV in
one sweep, where numpy takes the samples, converts them to Y, Cb and Cr and interleaves them in
five passes with full-size temporaries.

Per pixel pair (samples 2k and 2k + 1, each the site ``index[k]`` holds then, black outside
``first <= k < stop``): Y of each from the BT.601 weights, Cb and Cr of the pair's mean colour,
as :func:`sims.video.fastpath.rgb_to_yuyv` computes them (studio range, rounded to nearest,
ties to even, saturated to 0..255).
"""

from __future__ import annotations

import numpy as np

from sims.video.compiled import lazy_kernel

__all__ = ["kernel"]


def _sample_yuyv(out, sites, index, first, stop, ycc):  # pragma: no cover - compiled
    """``out`` (rows, 2 * width) uint8 YUYV from ``sites`` (rows, sites_h, 3) float32 linear
    RGB; ``index`` (width,) int64: the site of each sample; ``ycc`` (3, 4) float32: the rows
    Y, Cb, Cr of the affine map from R, G, B to codes."""
    rows = sites.shape[0]
    width = index.shape[0]
    half = np.float32(0.5)
    codes = np.empty(4, np.float32)
    for r in range(rows):
        for k in range(0, width - 1, 2):
            r0 = g0 = b0 = r1 = g1 = b1 = np.float32(0.0)
            if first <= k < stop:
                s = index[k]
                r0, g0, b0 = sites[r, s, 0], sites[r, s, 1], sites[r, s, 2]
            if first <= k + 1 < stop:
                s = index[k + 1]
                r1, g1, b1 = sites[r, s, 0], sites[r, s, 1], sites[r, s, 2]
            mr = half * (r0 + r1)
            mg = half * (g0 + g1)
            mb = half * (b0 + b1)
            codes[0] = ycc[0, 0] * r0 + ycc[0, 1] * g0 + ycc[0, 2] * b0 + ycc[0, 3]
            codes[1] = ycc[1, 0] * mr + ycc[1, 1] * mg + ycc[1, 2] * mb + ycc[1, 3]
            codes[2] = ycc[0, 0] * r1 + ycc[0, 1] * g1 + ycc[0, 2] * b1 + ycc[0, 3]
            codes[3] = ycc[2, 0] * mr + ycc[2, 1] * mg + ycc[2, 2] * mb + ycc[2, 3]
            for q in range(4):
                v = np.rint(codes[q])
                out[r, 2 * k + q] = 0 if v < 0.0 else (255 if v > 255.0 else np.uint8(v))


def _signature(numba):  # noqa: ANN001, ANN202 - numba's types
    t = numba.types
    return t.void(t.Array(t.uint8, 2, "C"), t.Array(t.float32, 3, "C"),
                  t.Array(t.int64, 1, "C", readonly=True), t.int64, t.int64,
                  t.Array(t.float32, 2, "C", readonly=True))


kernel = lazy_kernel(_sample_yuyv, _signature, "the fast path's YUYV packing")
