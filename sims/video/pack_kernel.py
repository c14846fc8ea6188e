"""The compiled pass of the fast path's colour output (:func:`sims.video.fastpath.
sites_to_yuyv`): a line of photo sites sampled at the grabber's instants and packed as YUYV in
one sweep, where numpy takes the samples, converts them to Y, Cb and Cr and interleaves them in
five passes with full-size temporaries.

Per pixel pair (samples 2k and 2k + 1, each the site ``index[k]`` holds then, black outside
``first <= k < stop``): Y of each from the BT.601 weights, Cb and Cr of the pair's mean colour,
as :func:`sims.video.fastpath.rgb_to_yuyv` computes them (studio range, rounded to nearest,
ties to even, saturated to 0..255).

:func:`sensor_kernel`: a colour camera's sensor and grabber in one sweep, the CCD's traits
(:mod:`sims.video.exposure_kernel`) and this packing a sensor row at a time, so the exposed
image is never stored: each row is exposed into a row buffer (which stays in the cache), its
defective sites set, and the row sampled and packed at once. Half the memory traffic of the
two passes (the exposed float32 image, 5.3 MB a PAL frame, written and read back), the same
codes bit for bit (no fastmath: the rounding must match numpy's): a colour frame of the
built-in robot's left camera in about 0.62 of the two steps' CPU (11.0 against 17.8 ms, and
18.3 against 29.7 ms with the machine slower, one run each). Order per row (bottom row
first, for the smear's running sums): PRNU gain, saturation with the column smear, read
noise (``noise[start + k]`` for the k-th value of the image in C order), each its own
branch-free loop over the row, the row's defects (sites set to their level on every
channel), then the pairs by :func:`pack_row`, as :func:`kernel` packs them. With the traits
in separate loops and Y coded once per site, the left camera's whole frame (render, traits,
packing) took 7.2 ms against 9.5 before (best of 8 batches of 15 frames, this VM). Both
kernels live in this file because numba's cache follows a kernel's own source file: a
change to the routine they share renews both.
"""

from __future__ import annotations

import numpy as np

from sims.video.compiled import lazy_kernel

__all__ = ["code", "kernel", "pack_row", "sensor_kernel"]


def code(value):  # pragma: no cover - compiled
    """One float32 code rounded to nearest (ties to even) and saturated to 0..255."""
    return np.uint8(min(max(np.rint(value), np.float32(0.0)), np.float32(255.0)))


def pack_row(out_row, line, index, first, stop, ycc, luma):  # pragma: no cover - compiled
    """One line: ``out_row`` (2 * width,) uint8 YUYV from ``line`` (sites_h * 3,) float32
    linear R, G, B of each site in turn; ``luma``: a (sites_h,) uint8 scratch. Y is coded
    once per site (a sample's Y is its site's: the samples outnumber the sites), Cb and Cr
    once per pair. Compiled into the kernels that call it
    (:func:`sims.video.compiled.lazy_kernel` ``helpers``)."""
    width = index.shape[0]
    sites = line.shape[0] // 3
    half = np.float32(0.5)
    zero = np.float32(0.0)
    y0, y1, y2, y3 = ycc[0, 0], ycc[0, 1], ycc[0, 2], ycc[0, 3]
    u0, u1, u2, u3 = ycc[1, 0], ycc[1, 1], ycc[1, 2], ycc[1, 3]
    v0, v1, v2, v3 = ycc[2, 0], ycc[2, 1], ycc[2, 2], ycc[2, 3]
    for i in range(sites):
        luma[i] = code(y0 * line[3 * i] + y1 * line[3 * i + 1] + y2 * line[3 * i + 2] + y3)
    black = code(y0 * zero + y1 * zero + y2 * zero + y3)
    for k in range(0, width - 1, 2):
        r0 = g0 = b0 = r1 = g1 = b1 = zero
        ya = yb = black
        if first <= k < stop:
            site = index[k]
            q = site * 3
            r0, g0, b0 = line[q], line[q + 1], line[q + 2]
            ya = luma[site]
        if first <= k + 1 < stop:
            site = index[k + 1]
            q = site * 3
            r1, g1, b1 = line[q], line[q + 1], line[q + 2]
            yb = luma[site]
        mr = half * (r0 + r1)
        mg = half * (g0 + g1)
        mb = half * (b0 + b1)
        out_row[2 * k] = ya
        out_row[2 * k + 1] = code(u0 * mr + u1 * mg + u2 * mb + u3)
        out_row[2 * k + 2] = yb
        out_row[2 * k + 3] = code(v0 * mr + v1 * mg + v2 * mb + v3)


def _sample_yuyv(out, sites, index, first, stop, ycc):  # pragma: no cover - compiled
    """``out`` (rows, 2 * width) uint8 YUYV from ``sites`` (rows, sites_h, 3) float32 linear
    RGB; ``index`` (width,) int64: the site of each sample; ``ycc`` (3, 4) float32: the rows
    Y, Cb, Cr of the affine map from R, G, B to codes."""
    luma = np.empty(sites.shape[1], np.uint8)
    for r in range(sites.shape[0]):
        pack_row(out[r], sites[r].reshape(-1), index, first, stop, ycc, luma)


def _signature(numba):  # noqa: ANN001, ANN202 - numba's types
    t = numba.types
    return t.void(t.Array(t.uint8, 2, "C"), t.Array(t.float32, 3, "C"),
                  t.Array(t.int64, 1, "C", readonly=True), t.int64, t.int64,
                  t.Array(t.float32, 2, "C", readonly=True))


kernel = lazy_kernel(_sample_yuyv, _signature, "the fast path's YUYV packing",
                     helpers=(code, pack_row))


def _expose_yuyv(out, image, gain, smear, fraction, sigma, noise, start, defect_rows,
                 defect_cols, defect_levels, index, first, stop,
                 ycc):  # pragma: no cover - compiled
    """``out`` (rows, 2 * width) uint8 YUYV from ``image`` (rows, cols, 3) float32 linear
    RGB. ``gain`` (rows, cols): PRNU (0 x 0: none); ``defect_*``: sites sorted by row;
    ``index`` (width,): the site of each sample; ``ycc`` (3, 4): Y, Cb, Cr rows. Each trait
    is its own loop over the row (no branch inside, so the smear and the noise vectorise)."""
    rows, cols, channels = image.shape
    line_width = cols * channels
    prnu = gain.shape[0] > 0
    flat = image.reshape(rows, line_width)
    below = np.zeros(line_width, np.float32)
    exposed = np.empty(line_width, np.float32)
    luma = np.empty(cols, np.uint8)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    f = np.float32(fraction)
    s = np.float32(sigma)
    defect = defect_rows.shape[0] - 1          # walked from the last row up
    for r in range(rows - 1, -1, -1):
        line = flat[r]
        if prnu:                    # R, G, B: the three channels pack_row reads
            g_row = gain[r]
            for c in range(cols):
                g = g_row[c]
                exposed[3 * c] = line[3 * c] * g
                exposed[3 * c + 1] = line[3 * c + 1] * g
                exposed[3 * c + 2] = line[3 * c + 2] * g
        else:
            exposed[:] = line
        if smear:
            for k in range(line_width):
                value = exposed[k]
                excess = max(value - one, zero)
                exposed[k] = min(value, one) + f * below[k]
                below[k] += excess
        if sigma > 0.0:
            row_noise = noise[start + r * line_width:start + (r + 1) * line_width]
            for k in range(line_width):
                exposed[k] += s * row_noise[k]
        while defect >= 0 and defect_rows[defect] > r:
            defect -= 1
        while defect >= 0 and defect_rows[defect] == r:
            c = defect_cols[defect]
            for ch in range(channels):
                exposed[c * channels + ch] = defect_levels[defect]
            defect -= 1
        pack_row(out[r], exposed, index, first, stop, ycc, luma)


def _sensor_signature(numba):  # noqa: ANN001, ANN202 - numba's types
    t = numba.types
    fixed2 = t.Array(t.float32, 2, "C", readonly=True)
    table = t.Array(t.float32, 1, "C", readonly=True)
    ints = t.Array(t.int64, 1, "C", readonly=True)
    return t.void(t.Array(t.uint8, 2, "C"), t.Array(t.float32, 3, "C"), fixed2, t.boolean,
                  t.float64, t.float64, table, t.int64, ints, ints, table, ints, t.int64,
                  t.int64, fixed2)


sensor_kernel = lazy_kernel(_expose_yuyv, _sensor_signature,
                            "the colour sensor's traits and YUYV packing", helpers=(code, pack_row))
