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
    values ``noise[start + k]`` for the k-th value of the image in C order."""
    rows, cols, channels = image.shape
    prnu = gain.shape[0] > 0
    below = np.zeros((cols, channels), np.float32)   # excess charge further down the column
    for r in range(rows - 1, -1, -1):
        base = start + r * cols * channels
        for c in range(cols):
            g = gain[r, c] if prnu else np.float32(1.0)
            for ch in range(channels):
                value = image[r, c, ch] * g
                if smear:
                    excess = value - np.float32(1.0)
                    if excess > 0.0:
                        value = np.float32(1.0)
                    value += np.float32(fraction * below[c, ch])
                    if excess > 0.0:
                        below[c, ch] += excess
                if sigma > 0.0:
                    value += np.float32(sigma) * noise[base + c * channels + ch]
                out[r, c, ch] = value


def _signature(numba):  # noqa: ANN001, ANN202 - numba's types
    """The kernel's types: the PRNU map and the noise table are read-only cached arrays."""
    t = numba.types
    image = t.Array(t.float32, 3, "C")
    fixed = t.Array(t.float32, 2, "C", readonly=True)
    table = t.Array(t.float32, 1, "C", readonly=True)
    return t.void(image, image, fixed, t.boolean, t.float64, t.float64, table, t.int64)


kernel = lazy_kernel(_expose, _signature, "the CCD traits")
