"""The compiled pass of a CCD's traits (:func:`sims.video.camera.apply_traits`): photo response
non-uniformity, saturation with the column smear, and read noise, in one sweep of the sites.

:func:`_expose` walks the sites from the bottom row up, so the excess charge of every saturated
site below a site (the smear) is a running sum per column and channel: one pass over the image
and no full-size temporaries, where numpy needs a mask, a reversed cumulative sum and several
copies. The defective sites, a handful, are set afterwards by the caller.
"""

from __future__ import annotations

import numpy as np

from sims.video.compiled import lazy_kernel

__all__ = ["kernel"]


def _expose(out, image, gain, smear, fraction, sigma, noise, start):  # pragma: no cover
    """Write the sensor's output for ``image`` (rows, cols, C) float32 into ``out`` (same).

    ``gain`` (rows, cols) float32: each site's PRNU gain (a 0 x 0 array: none). ``smear``:
    values above 1.0 clip at 1.0 and every site above them in the column gains ``fraction``
    times the summed excess below it. ``sigma``: read noise sigma (0: none), the unit Gaussian
    values ``noise[start + k]`` for the k-th value of the image in C order. Branch-free in the
    inner loop (min and max), so it vectorises."""
    rows, cols, channels = image.shape
    width = cols * channels
    prnu = gain.shape[0] > 0
    flat_in = image.reshape(rows, width)
    flat_out = out.reshape(rows, width)
    below = np.zeros(width, np.float32)        # excess charge further down the column
    site_gain = np.ones(width, np.float32)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    f = np.float32(fraction)
    s = np.float32(sigma)
    for r in range(rows - 1, -1, -1):
        if prnu:                               # each site's gain on each of its channels
            row_gain = gain[r]
            for c in range(cols):
                for ch in range(channels):
                    site_gain[c * channels + ch] = row_gain[c]
        line = flat_in[r]
        dst = flat_out[r]
        base = start + r * width
        if smear:
            for k in range(width):
                value = line[k] * site_gain[k]
                excess = max(value - one, zero)
                dst[k] = min(value, one) + f * below[k]
                below[k] += excess
        else:
            for k in range(width):
                dst[k] = line[k] * site_gain[k]
        if sigma > 0.0:
            for k in range(width):
                dst[k] += s * noise[base + k]


def _signature(numba):  # noqa: ANN001, ANN202 - numba's types
    """The kernel's types: the PRNU map and the noise table are read-only cached arrays."""
    t = numba.types
    image = t.Array(t.float32, 3, "C")
    fixed = t.Array(t.float32, 2, "C", readonly=True)
    table = t.Array(t.float32, 1, "C", readonly=True)
    return t.void(image, image, fixed, t.boolean, t.float64, t.float64, table, t.int64)


kernel = lazy_kernel(_expose, _signature, "the CCD traits", fastmath=True)
