"""The compiled inner loop of painting a mover into a camera's sites
(:func:`sims.video.intruders.paint_box`): one pass over the sites of a box, each site's ray
met with the mover's faces, then (where a face is hit) with the room, then shaded and written.

:func:`paint_sites` is :func:`sims.video.intruders.paint_movers` (the reference: every face,
every site, numpy) written site by site, with the same float64 operations in the same order
(numba compiles without fast-math, so nothing is fused or reordered), the same ties (the first
of the nearest faces wins) and the same float32 rounding of the colour, so its output is bit
for bit the reference's; tests compare the two. The numpy version of
:func:`sims.video.intruders.paint_box` is its fallback where numba cannot compile.

Compiled on first use (:func:`kernel`; a camera twin's warm-up asks for it) and kept in numba's
cache (``__pycache__`` beside this file, or ``NUMBA_CACHE_DIR``): ~0.1 s to load in a later
process, ~1-2 s to compile where no cache is writable.

Units: metres; rays unnormalised (a camera ray is (x, y, 1) in the camera frame, so the ray
parameter of a hit is its depth along the optical axis [m]); colours linear RGB.
"""

from __future__ import annotations

import math

import numpy as np

from sims.video.compiled import lazy_kernel

__all__ = ["kernel"]


def _paint_sites(image, rays, world, rot, centre, r0, r1, c0, c1, faces, normals, height,
                 reach, walls, wall_height, colours, b0, b1, gain):  # pragma: no cover - compiled
    """Paint one mover into ``image`` (rows, cols, 3) float32 at the sites ``r0:r1, c0:c1``
    and return how many sites it covers.

    ``rays`` (rows, cols, 3) float64: each site's ray, in the world frame if ``world``, else
    the camera-frame (x, y, 1) that ``rot`` (the camera's R, X_cam = R X_world + t) turns into
    the world ray (x R[0] + y R[1]) + R[2]; ``centre`` (3,): the optical centre [m, world].
    ``faces`` (F, 4): the mover's vertical faces [x1, y1, x2, y2] from the floor to ``height``
    [m], ``normals`` (F, 2) their unit normals. The room: ``reach`` (rows, cols), the ray
    parameter of each site's first hit in the static room, or (a 0 x 0 array) the floor, the
    ceiling at ``wall_height`` [m] and the walls ``walls`` (W, 4) that may stand in front of
    the mover. ``colours`` (3, 3) float32: the surface below ``b0``, below ``b1`` and above
    [m]; ``gain``: the lights."""
    cx = centre[0]
    cy = centre[1]
    cz = centre[2]
    nf = faces.shape[0]
    fk = np.empty((nf, 5))           # per face: ex, ey, wx, wy and the numerator of lambda
    for f in range(nf):
        ex = faces[f, 2] - faces[f, 0]
        ey = faces[f, 3] - faces[f, 1]
        wx = faces[f, 0] - cx
        wy = faces[f, 1] - cy
        fk[f, 0] = ex
        fk[f, 1] = ey
        fk[f, 2] = wx
        fk[f, 3] = wy
        fk[f, 4] = wx * ey - wy * ex
    nw = walls.shape[0]
    wk = np.empty((nw, 5))
    for f in range(nw):
        ex = walls[f, 2] - walls[f, 0]
        ey = walls[f, 3] - walls[f, 1]
        wx = walls[f, 0] - cx
        wy = walls[f, 1] - cy
        wk[f, 0] = ex
        wk[f, 1] = ey
        wk[f, 2] = wx
        wk[f, 3] = wy
        wk[f, 4] = wx * ey - wy * ex
    use_reach = reach.shape[0] > 0
    painted = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            if world:
                dx = rays[r, c, 0]
                dy = rays[r, c, 1]
                dz = rays[r, c, 2]
            else:
                x = rays[r, c, 0]
                y = rays[r, c, 1]
                w = rays[r, c, 2]
                dx = x * rot[0, 0] + y * rot[1, 0] + w * rot[2, 0]
                dy = x * rot[0, 1] + y * rot[1, 1] + w * rot[2, 1]
                dz = x * rot[0, 2] + y * rot[1, 2] + w * rot[2, 2]
            # the faces' and (below) the walls' hit tests are written out, not shared: an
            # inlined helper returning (lambda, index) doubled the painting's time (4.6 ->
            # 8.9 ms for a person 0.5 m ahead, measured in one session)
            best = np.inf
            which = -1
            for f in range(nf):
                denom = dx * fk[f, 1] - dy * fk[f, 0]
                lam = fk[f, 4] / denom
                if not (lam > 0.0 and lam < best):
                    continue
                s = (fk[f, 2] * dy - fk[f, 3] * dx) / denom
                if not (s >= 0.0 and s <= 1.0):
                    continue
                z = cz + lam * dz
                if not (z >= 0.0 and z <= height):
                    continue
                best = lam
                which = f
            if which < 0:
                continue
            if use_reach:
                room = reach[r, c]
            else:
                if dz < 0.0:
                    room = -cz / dz
                elif dz > 0.0:
                    room = (wall_height - cz) / dz
                else:
                    room = np.inf
                for f in range(nw):
                    if not best < room:
                        break
                    denom = dx * wk[f, 1] - dy * wk[f, 0]
                    lam = wk[f, 4] / denom
                    if not (lam > 0.0 and lam < room):
                        continue
                    s = (wk[f, 2] * dy - wk[f, 3] * dx) / denom
                    if not (s >= 0.0 and s <= 1.0):
                        continue
                    z = cz + lam * dz
                    if not (z >= 0.0 and z <= wall_height):
                        continue
                    room = lam
            if not best < room:
                continue
            zb = cz + best * dz
            cosine = abs(dx * normals[which, 0] + dy * normals[which, 1]) / math.hypot(dx, dy)
            g = gain * (0.55 + 0.45 * cosine)
            k = 0 if zb < b0 else (1 if zb < b1 else 2)
            for ch in range(3):
                image[r, c, ch] = np.float32(np.float64(colours[k, ch]) * g)
            painted += 1
    return painted


_SIGNATURE = ("int64(float32[:, :, :], float64[:, :, :], boolean, float64[:, :], float64[:], "
              "int64, int64, int64, int64, float64[:, :], float64[:, :], float64, "
              "float64[:, :], float64[:, :], float64, float32[:, :], float64, float64, float64)")
kernel = lazy_kernel(_paint_sites, _SIGNATURE, "the mover painting")
