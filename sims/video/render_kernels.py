"""The compiled inner loop of the column renderer (:mod:`sims.video.column_render`): the walls
of one field, a site column at a time.

For a level camera with an undistorted lens, every site of a column looks along one vertical
plane, so the column's wall (if its ray meets one) is seen between two rows, and down the column
the wall's texture coordinate is fixed across (``u``) and linear in the site's normalised row
``y``: ``atlas_y = v + range / (horizontal * texel) * y``. :func:`_wall_columns` samples it
bilinearly from the atlas stored column-major (``texels_t[x, y]``: a texel column is contiguous,
so a site column reads two runs of memory) and writes the rounded uint16 texel value, as
``cv2.remap`` would, into the field's buffer; rows above and below keep the ceiling and the
floor already warped there.

Compiled on first use (:func:`kernel`, :mod:`sims.video.compiled`); where numba cannot
compile, :mod:`sims.video.column_render` loops over the columns in numpy.
"""

from __future__ import annotations

import math

from sims.video.compiled import lazy_kernel

__all__ = ["kernel"]


def _wall_columns(out, texels_t, ranges, u, v, horizontal, y0, dy, below_m, above_m,
                  inv_tau):  # pragma: no cover - compiled
    """Write the wall sites of one field into ``out`` (field rows, cols, C) uint16.

    Per column: the horizontal ``ranges`` [m] to the wall its ray meets (inf: none), the wall's
    atlas x ``u`` and the atlas y ``v`` of the camera's height on it, and the ray's
    ``horizontal`` length per unit of optical depth (sqrt(1 + x^2)). Field row ``j`` has
    normalised row ``y = y0 + dy * j``; the wall spans ``-above_m * horizontal / range <= y <=
    below_m * horizontal / range`` (``below_m``: the camera's height, ``above_m``: the ceiling's
    height above it [m]). ``texels_t`` (atlas cols, atlas rows, C) uint16, ``inv_tau`` = 1 /
    texel [1/m]."""
    rows, cols, channels = out.shape
    width, height = texels_t.shape[0], texels_t.shape[1]
    for c in range(cols):
        reach = ranges[c]
        if not reach < 1e300:
            continue
        h = horizontal[c]
        lo = -above_m * h / reach
        hi = below_m * h / reach
        j_lo = max(int(math.ceil((lo - y0) / dy)), 0)
        j_hi = min(int(math.floor((hi - y0) / dy)), rows - 1)
        if j_lo > j_hi:
            continue
        x = u[c]
        xf = math.floor(x)
        x0 = min(max(int(xf), 0), width - 2)
        wx = min(max(x - x0, 0.0), 1.0)
        gain_y = reach / h * inv_tau
        base = v[c] + gain_y * y0
        step = gain_y * dy
        left_column = texels_t[x0]
        right_column = texels_t[x0 + 1]
        for j in range(j_lo, j_hi + 1):
            y = base + step * j
            yf = math.floor(y)
            y_0 = min(max(int(yf), 0), height - 2)
            wy = min(max(y - y_0, 0.0), 1.0)
            la, lb = left_column[y_0], left_column[y_0 + 1]
            ra, rb = right_column[y_0], right_column[y_0 + 1]
            site = out[j, c]
            if channels == 3:           # colour: the channels unrolled
                for ch in (0, 1, 2):
                    left = float(la[ch]) + wy * (float(lb[ch]) - float(la[ch]))
                    right = float(ra[ch]) + wy * (float(rb[ch]) - float(ra[ch]))
                    site[ch] = int(left + wx * (right - left) + 0.5)
                continue
            for ch in range(channels):
                left = float(la[ch]) + wy * (float(lb[ch]) - float(la[ch]))
                right = float(ra[ch]) + wy * (float(rb[ch]) - float(ra[ch]))
                site[ch] = int(left + wx * (right - left) + 0.5)


_SIGNATURE = ("void(uint16[:, :, ::1], uint16[:, :, ::1], float64[::1], float64[::1], "
              "float64[::1], float64[::1], float64, float64, float64, float64, float64)")

kernel = lazy_kernel(_wall_columns, _SIGNATURE, "the camera twin's wall columns")
