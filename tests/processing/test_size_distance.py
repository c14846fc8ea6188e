"""Distance from size (chapter 8.8.1): exact on synthetic pinhole projections, and the
child-mistaken-for-adult error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from processing.size_distance import distance_from_area, distance_from_height, size_model_error

FOCAL_PX = 800.0


def _project_rectangle(width: float, height: float, centre: tuple[float, float, float]):
    """Pixel corners of a fronto-parallel width x height rectangle centred at (X, Y, Z)."""
    cx, cy, cz = centre
    corners = np.array(
        [[cx - width / 2, cy - height / 2], [cx + width / 2, cy - height / 2],
         [cx + width / 2, cy + height / 2], [cx - width / 2, cy + height / 2]]
    )
    return FOCAL_PX * corners / cz


def _polygon_area(pts: np.ndarray) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


@pytest.mark.parametrize("centre", [(0.0, 0.0, 2.5), (1.3, -0.4, 7.0), (-3.0, 0.8, 19.0)])
def test_exact_on_synthetic_projections(centre):
    width, height = 0.45, 1.75
    px = _project_rectangle(width, height, centre)
    area_px = _polygon_area(px)
    assert distance_from_area(area_px, width * height, FOCAL_PX) == pytest.approx(
        centre[2], rel=1e-12
    )
    height_px = px[2, 1] - px[1, 1]
    assert distance_from_height(height_px, height, FOCAL_PX) == pytest.approx(
        centre[2], rel=1e-12
    )


def test_area_scales_with_inverse_square_distance():
    a_near = _polygon_area(_project_rectangle(1.0, 1.0, (0.0, 0.0, 3.0)))
    a_far = _polygon_area(_project_rectangle(1.0, 1.0, (0.0, 0.0, 6.0)))
    assert a_near / a_far == pytest.approx(4.0, rel=1e-12)
    # the chapter's unit focal length form a = A / Pz^2
    assert distance_from_area(1.0 / 3.0**2, 1.0, 1.0) == pytest.approx(3.0, rel=1e-12)


def test_child_taken_for_adult_is_placed_too_far():
    child_h, adult_h, aspect = 1.1, 1.8, 0.28          # same body proportions
    child_area = aspect * child_h * child_h
    adult_area = aspect * adult_h * adult_h
    true_z = 12.0
    measured = _polygon_area(_project_rectangle(aspect * child_h, child_h, (0.5, 0.0, true_z)))
    est, true, rel = size_model_error(adult_area, child_area, measured, FOCAL_PX)
    assert true == pytest.approx(true_z, rel=1e-12)
    assert est == pytest.approx(true_z * adult_h / child_h, rel=1e-12)   # 19.6 m, not 12 m
    assert rel == pytest.approx(adult_h / child_h - 1.0, rel=1e-12)      # +63.6 %
    assert rel == pytest.approx(0.6364, abs=1e-4)
    # with a linear size model the factor is the same
    height_px = FOCAL_PX * child_h / true_z
    assert distance_from_height(height_px, adult_h, FOCAL_PX) / true_z == pytest.approx(
        adult_h / child_h, rel=1e-12
    )


def test_underestimated_size_places_object_too_near():
    est, true, rel = size_model_error(0.5, 2.0, 1000.0, FOCAL_PX)
    assert est < true
    assert rel == pytest.approx(math.sqrt(0.25) - 1.0, rel=1e-12)


@pytest.mark.parametrize(
    "args", [(0.0, 1.0, 800.0), (10.0, -1.0, 800.0), (10.0, 1.0, 0.0), (math.nan, 1.0, 800.0),
             (math.inf, 1.0, 800.0)]
)
def test_rejects_non_positive_inputs(args):
    with pytest.raises(ValueError):
        distance_from_area(*args)
    with pytest.raises(ValueError):
        distance_from_height(*args)
