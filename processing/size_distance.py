"""Distance from size (chapter 8.8.1): the size depth cue with a pinhole camera.

Pure functions, SI units: areas in m^2 and px^2, lengths in m and px, focal length in px.

Model. A planar object of true area ``A`` (e.g. ``A = Px * Py``) facing the camera
(fronto-parallel) at depth ``Z`` along the optical axis projects, under the pinhole model
``x = f X / Z``, to a copy scaled by ``f / Z`` in each direction, so its image area is::

    a = f^2 A / Z^2          =>   Z = f sqrt(A / a)

(the chapter's ``a = A / Pz^2`` with ``f = 1``). A linear size ``H`` (height) likewise projects
to ``h = f H / Z`` so ``Z = f H / h``. ``Z`` is depth along the optical axis, not the Euclidean
range; for a fronto-parallel object the relation holds also off-axis. Square pixels are
assumed (for ``fx != fy`` use ``f = sqrt(fx * fy)`` for areas).

The distance can only be estimated with a model of the object's size; a wrong model scales the
distance. Assuming area ``A'`` instead of ``A`` gives ``Z' / Z = sqrt(A' / A)`` -- for a
similar shape (area ~ height^2) this is the height ratio ``H' / H``. The chapter's example: a
1.1 m child perceived as a 1.8 m adult is placed ``1.8 / 1.1 = 1.64`` times too far away
(+64 %), so the driver reacts too late.
"""

from __future__ import annotations

import math

__all__ = ["distance_from_area", "distance_from_height", "size_model_error"]


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


def distance_from_area(projected_area_px2: float, true_area_m2: float, focal_px: float) -> float:
    """Depth [m] of a fronto-parallel object of area ``true_area_m2`` whose image covers
    ``projected_area_px2``: ``Z = f sqrt(A / a)``."""
    a = _positive("projected_area_px2", projected_area_px2)
    area = _positive("true_area_m2", true_area_m2)
    f = _positive("focal_px", focal_px)
    return f * math.sqrt(area / a)


def distance_from_height(
    projected_height_px: float, true_height_m: float, focal_px: float
) -> float:
    """Depth [m] of an object of linear size ``true_height_m`` (parallel to the image plane)
    that projects to ``projected_height_px``: ``Z = f H / h``."""
    h = _positive("projected_height_px", projected_height_px)
    height = _positive("true_height_m", true_height_m)
    f = _positive("focal_px", focal_px)
    return f * height / h


def size_model_error(
    assumed_area_m2: float, true_area_m2: float, measured_area_px2: float, focal_px: float
) -> tuple[float, float, float]:
    """Effect of a wrong size model on the distance estimate.

    Returns ``(estimated_distance, true_distance, relative_error)`` where the estimate uses the
    assumed area, the true distance the true one, and ``relative_error = estimated / true - 1
    = sqrt(assumed / true) - 1`` (independent of the measurement and focal length). Positive:
    the object is believed farther away than it is.

    Example (chapter 8.8.1): a child 1.1 m tall taken for a 1.8 m adult of the same
    proportions, ``assumed / true = (1.8 / 1.1)^2``, gives ``relative_error = 1.8 / 1.1 - 1
    = 0.636``.
    """
    estimated = distance_from_area(measured_area_px2, assumed_area_m2, focal_px)
    true = distance_from_area(measured_area_px2, true_area_m2, focal_px)
    return estimated, true, estimated / true - 1.0
