"""Landmark localisation (chapter 8.7.2): three-landmark triangulation and its uncertainty
region, least-squares pose from N landmarks, and the EKF fusing odometry with landmark fixes.

Ground truth is a known camera pose and known landmark positions; measurements are generated
from them here (independently of the module's own projection helpers) and noise is added at
the stated levels with fixed seeds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from processing.landmark_localisation import (
    DegenerateGeometryError,
    Pose,
    PoseKalmanFilter,
    least_squares_pose,
    triangulate_three,
    triangulation_uncertainty,
)

TRUE_POSE = Pose(1.2, 0.7, 0.6)
# Six landmarks in front of the camera, 4-8 m away, bearings -40 .. +45 deg.
LANDMARKS = np.array(
    [[6.176, 0.21], [8.037, 2.2], [4.686, 2.662], [6.918, 6.295], [3.75, 5.573], [2.398, 7.089]]
)
TRIPLE = [0, 2, 5]
FOCAL_PX = 600.0


def wrap(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def true_bearings(pose: Pose, landmarks: np.ndarray) -> np.ndarray:
    """Bearing = direction to the landmark minus heading, CCW positive."""
    d = landmarks - np.array([pose.x, pose.z])
    return wrap(np.arctan2(d[:, 1], d[:, 0]) - pose.theta)


def pose_error(est: Pose, true: Pose) -> np.ndarray:
    return np.array([est.x - true.x, est.z - true.z, wrap(est.theta - true.theta)])


# ------------------------------------------------------------------------ triangulation


@pytest.mark.parametrize(
    "pose", [TRUE_POSE, Pose(0.0, 0.0, 0.0), Pose(-2.0, 1.5, 3.1), Pose(9.0, 9.5, -2.5)]
)
def test_triangulation_recovers_true_pose_from_exact_bearings(pose):
    lm = LANDMARKS[TRIPLE]
    est = triangulate_three(lm, true_bearings(pose, lm))
    assert np.abs(pose_error(est, pose)).max() < 1e-9


def test_triangulation_does_not_depend_on_landmark_order():
    lm = LANDMARKS[TRIPLE]
    b = true_bearings(TRUE_POSE, lm) + np.radians([0.3, -0.2, 0.4])
    ref = triangulate_three(lm, b)
    for perm in ([1, 0, 2], [2, 1, 0], [1, 2, 0]):
        est = triangulate_three(lm[perm], b[perm])
        assert np.abs(pose_error(est, ref)).max() < 1e-12


def test_camera_on_circle_through_landmarks_is_degenerate():
    radius = 5.0
    ang = np.radians([10.0, 50.0, 100.0])
    lm = np.c_[radius * np.cos(ang), radius * np.sin(ang)]
    cam = Pose(radius * math.cos(math.radians(-120)), radius * math.sin(math.radians(-120)), 1.0)
    with pytest.raises(DegenerateGeometryError, match="circle through all three"):
        triangulate_three(lm, true_bearings(cam, lm))
    assert issubclass(DegenerateGeometryError, ValueError)
    # just off the circle it is solvable again
    off = Pose(cam.x * 0.9, cam.z * 0.9, 1.0)
    assert np.abs(pose_error(triangulate_three(lm, true_bearings(off, lm)), off)).max() < 1e-6


def test_landmarks_in_the_same_direction_are_degenerate():
    lm = np.array([[2.0, 0.0], [4.0, 0.0], [3.0, 3.0]])  # first two collinear with camera
    with pytest.raises(DegenerateGeometryError):
        triangulate_three(lm, true_bearings(Pose(0.0, 0.0, 0.2), lm))


def test_truth_is_inside_uncertainty_region_for_bounded_bearing_noise():
    """Bearing errors uniform in +-0.5 deg: the true position lies in the region computed from
    the noisy bearings, and the noisy estimate in the region around the exact bearings."""
    lm = LANDMARKS[TRIPLE]
    b = true_bearings(TRUE_POSE, lm)
    e = math.radians(0.5)
    around_truth = triangulation_uncertainty(lm, b, e)
    rng = np.random.default_rng(20240501)
    trials, truth_inside, est_inside, errors = 300, 0, 0, []
    for _ in range(trials):
        noisy = b + rng.uniform(-e, e, size=3)
        region = triangulation_uncertainty(lm, noisy, e)
        truth_inside += region.contains([TRUE_POSE.x, TRUE_POSE.z])
        est = triangulate_three(lm, noisy)
        est_inside += around_truth.contains([est.x, est.z])
        errors.append([est.x - TRUE_POSE.x, est.z - TRUE_POSE.z])
    assert truth_inside >= 0.95 * trials
    assert est_inside >= 0.95 * trials
    errors = np.array(errors)
    assert np.hypot(*errors.T).max() > 0.01  # the noise does move the estimate
    # ... and the region is not a trivially huge one: a point 3 region-radii away is outside
    radius = np.linalg.norm(around_truth.polygon - around_truth.centre, axis=1).max()
    assert not around_truth.contains(around_truth.centre + [3 * radius, 0.0])
    assert not around_truth.contains(around_truth.centre + [0.0, -3 * radius])


def test_uncertainty_region_grows_with_error_level():
    lm = LANDMARKS[TRIPLE]
    b = true_bearings(TRUE_POSE, lm)
    regions = [triangulation_uncertainty(lm, b, math.radians(d)) for d in (0.25, 0.5, 1.0)]
    areas = [r.area for r in regions]
    assert areas[0] < areas[1] < areas[2]
    assert 3.5 < areas[2] / areas[1] < 4.5   # ~quadratic in the error for small errors
    assert all(regions[2].contains(p) for p in regions[1].polygon)
    assert np.trace(regions[2].covariance) > 3.5 * np.trace(regions[1].covariance)
    assert all(np.allclose(r.centre, [TRUE_POSE.x, TRUE_POSE.z], atol=1e-9) for r in regions)
    assert regions[1].corners.shape == (8, 2)


def test_uncertainty_covariance_matches_monte_carlo():
    lm = LANDMARKS[TRIPLE]
    b = true_bearings(TRUE_POSE, lm)
    e = math.radians(0.5)
    region = triangulation_uncertainty(lm, b, e)
    rng = np.random.default_rng(7)
    pts = np.array(
        [triangulate_three(lm, b + rng.uniform(-e, e, 3)).position for _ in range(2000)]
    )
    mc = np.cov(pts.T)
    assert np.allclose(region.covariance, mc, rtol=0.15, atol=0.1 * np.abs(mc).max())
    sig = math.radians(0.2)
    assert np.allclose(region.covariance_for_sigma(sig), region.covariance * 3 * sig**2 / e**2)


# ------------------------------------------------------------------------ least squares


@pytest.mark.parametrize("focal", [None, FOCAL_PX])
def test_least_squares_exact_data_gives_true_pose(focal):
    b = true_bearings(TRUE_POSE, LANDMARKS)
    meas = b if focal is None else focal * np.tan(b)
    seed = Pose(TRUE_POSE.x + 0.2, TRUE_POSE.z - 0.1, TRUE_POSE.theta + 0.1)
    est = least_squares_pose(LANDMARKS, meas, seed, focal_px=focal)
    assert est.converged
    assert np.abs(pose_error(est.pose, TRUE_POSE)).max() < 1e-9
    assert est.residual_rms < 1e-9


@pytest.mark.parametrize("focal", [None, FOCAL_PX])
@pytest.mark.parametrize("direction_deg", [0, 60, 135, 200, 290])
@pytest.mark.parametrize("dtheta_deg", [-20.0, 20.0])
def test_least_squares_converges_from_distant_seed(focal, direction_deg, dtheta_deg):
    b = true_bearings(TRUE_POSE, LANDMARKS)
    meas = b if focal is None else focal * np.tan(b)
    d = math.radians(direction_deg)
    seed = Pose(
        TRUE_POSE.x + 0.5 * math.cos(d),
        TRUE_POSE.z + 0.5 * math.sin(d),
        TRUE_POSE.theta + math.radians(dtheta_deg),
    )
    est = least_squares_pose(LANDMARKS, meas, seed, focal_px=focal)
    assert est.converged
    assert np.abs(pose_error(est.pose, TRUE_POSE)).max() < 1e-9


def test_least_squares_error_is_consistent_with_covariance():
    """0.3 deg Gaussian bearing noise, 200 trials: mean Mahalanobis^2 of the pose error ~ 3."""
    sigma = math.radians(0.3)
    b = true_bearings(TRUE_POSE, LANDMARKS)
    rng = np.random.default_rng(12345)
    d2, sigma_hat2 = [], []
    for _ in range(200):
        noisy = b + rng.normal(0.0, sigma, size=len(b))
        est = least_squares_pose(LANDMARKS, noisy, TRUE_POSE, measurement_sigma=sigma)
        err = pose_error(est.pose, TRUE_POSE)
        d2.append(err @ np.linalg.solve(est.covariance, err))
        sigma_hat2.append(
            least_squares_pose(LANDMARKS, noisy, TRUE_POSE).sigma ** 2
        )
    assert 2.5 < np.mean(d2) < 3.5
    assert 0.8 < np.mean(sigma_hat2) / sigma**2 < 1.2   # residual-based sigma is unbiased
    assert np.percentile(d2, 95) < 11.3                  # chi2(3) 99th percentile


def test_least_squares_image_coordinates_with_pixel_noise():
    sigma_px = 0.5
    b = true_bearings(TRUE_POSE, LANDMARKS)
    rng = np.random.default_rng(99)
    d2 = []
    for _ in range(100):
        u = FOCAL_PX * np.tan(b) + rng.normal(0.0, sigma_px, size=len(b))
        est = least_squares_pose(
            LANDMARKS, u, TRUE_POSE, focal_px=FOCAL_PX, measurement_sigma=sigma_px
        )
        err = pose_error(est.pose, TRUE_POSE)
        d2.append(err @ np.linalg.solve(est.covariance, err))
    assert 2.3 < np.mean(d2) < 3.7


_NOISE = np.random.default_rng(5).normal(0.0, math.radians(0.3), size=len(LANDMARKS))


@settings(max_examples=40, deadline=None)
@given(st.permutations(list(range(len(LANDMARKS)))))
def test_least_squares_invariant_to_landmark_order(perm):
    perm = list(perm)
    noisy = true_bearings(TRUE_POSE, LANDMARKS) + _NOISE
    seed = Pose(1.5, 0.4, 0.8)
    ref = least_squares_pose(LANDMARKS, noisy, seed)
    est = least_squares_pose(LANDMARKS[perm], noisy[perm], seed)
    assert np.abs(pose_error(est.pose, ref.pose)).max() < 1e-9
    assert np.allclose(est.covariance, ref.covariance, rtol=1e-6, atol=1e-15)
    assert est.residual_rms == pytest.approx(ref.residual_rms, rel=1e-6)


@pytest.mark.parametrize("noise_deg", [0.0, 0.4])
def test_least_squares_agrees_with_triangulation_for_three_landmarks(noise_deg):
    """Three bearings, three unknowns: both methods solve the same equations exactly (for
    noisy bearings too)."""
    lm = LANDMARKS[TRIPLE]
    b = true_bearings(TRUE_POSE, lm) + np.radians(noise_deg) * np.array([1.0, -0.6, 0.3])
    tri = triangulate_three(lm, b)
    ls = least_squares_pose(lm, b, Pose(1.5, 0.5, 0.5))
    assert ls.converged
    assert np.abs(pose_error(ls.pose, tri)).max() < 1e-9
    if noise_deg == 0.0:
        assert np.abs(pose_error(ls.pose, TRUE_POSE)).max() < 1e-9
    else:
        assert np.abs(pose_error(ls.pose, TRUE_POSE)).max() > 1e-3


def test_more_landmarks_reduce_covariance():
    sigma = math.radians(0.3)
    b = true_bearings(TRUE_POSE, LANDMARKS)
    three = least_squares_pose(LANDMARKS[:3], b[:3], TRUE_POSE, measurement_sigma=sigma)
    six = least_squares_pose(LANDMARKS, b, TRUE_POSE, measurement_sigma=sigma)
    assert np.trace(six.covariance[:2, :2]) < np.trace(three.covariance[:2, :2])
    # without a given sigma and no spare degrees of freedom the covariance is undefined
    assert np.isnan(least_squares_pose(LANDMARKS[:3], b[:3], TRUE_POSE).covariance).all()


def test_least_squares_rejects_bad_input():
    b = true_bearings(TRUE_POSE, LANDMARKS)
    with pytest.raises(ValueError):
        least_squares_pose(LANDMARKS[:2], b[:2], TRUE_POSE)
    with pytest.raises(ValueError):
        least_squares_pose(LANDMARKS, b[:5], TRUE_POSE)
    behind = Pose(TRUE_POSE.x, TRUE_POSE.z, TRUE_POSE.theta + math.pi)
    with pytest.raises(ValueError, match="behind"):
        least_squares_pose(LANDMARKS, FOCAL_PX * np.tan(b), behind, focal_px=FOCAL_PX)


# ------------------------------------------------------------------------ Kalman filter


def test_predict_follows_odometry_convention():
    kf = PoseKalmanFilter(Pose(1.0, 2.0, math.pi / 2), np.zeros((3, 3)))
    # heading +z: forward is +z, left is -x
    p = kf.predict([0.5, 0.2, 0.1], np.diag([1e-4, 1e-4, 1e-4]))
    assert p.x == pytest.approx(0.8) and p.z == pytest.approx(2.5)
    assert p.theta == pytest.approx(math.pi / 2 + 0.1)
    cov = kf.covariance
    assert cov[0, 0] == pytest.approx(1e-4) and cov[1, 1] == pytest.approx(1e-4)


def test_correct_wraps_heading_innovation():
    kf = PoseKalmanFilter(Pose(0.0, 0.0, math.pi - 0.01), np.diag([0.1, 0.1, 0.1]))
    c = kf.correct(Pose(0.0, 0.0, -math.pi + 0.01), np.diag([0.1, 0.1, 0.1]))
    assert c.innovation[2] == pytest.approx(0.02)
    assert abs(abs(kf.pose.theta) - math.pi) < 1e-9   # moved across +-pi, not through 0
    assert kf.covariance[2, 2] == pytest.approx(0.05)
    gated = kf.correct(Pose(5.0, 0.0, 0.0), np.diag([0.01, 0.01, 0.01]), gate=11.3)
    assert not gated.accepted and gated.nis > 11.3


def test_ekf_beats_dead_reckoning_with_biased_odometry():
    """Robot drives a loop with biased, noisy odometry (+4 % distance, +0.003 rad/step turn
    bias, 5 mm / 0.003 rad noise); every 10 steps a least-squares fix from 0.5 deg-noisy bearings
    to 8 surrounding landmarks corrects the EKF."""
    rng = np.random.default_rng(2024)
    ring = np.radians(np.arange(0, 360, 45) + 10.0)
    landmarks = np.c_[8.0 * np.cos(ring), 8.0 * np.sin(ring)]
    sigma_b = math.radians(0.5)
    steps, k = 300, 10
    true = Pose(3.0, 0.0, math.pi / 2)
    q = np.diag([0.008**2, 0.004**2, 0.005**2])
    kf = PoseKalmanFilter(true, np.diag([1e-4, 1e-4, 1e-4]))
    dead = true
    err_kf, err_dr, nis = [], [], []
    for i in range(steps):
        u_true = np.array([0.06, 0.0, 0.02])
        c, s = math.cos(true.theta), math.sin(true.theta)
        true = Pose(true.x + u_true[0] * c, true.z + u_true[0] * s, float(wrap(true.theta + 0.02)))
        odo = u_true * [1.04, 1.0, 1.0] + [0.0, 0.0, 0.003]
        odo = odo + rng.normal(0.0, [0.005, 0.002, 0.003])
        kf.predict(odo, q)
        cd, sd = math.cos(dead.theta), math.sin(dead.theta)
        dead = Pose(
            dead.x + odo[0] * cd - odo[1] * sd,
            dead.z + odo[0] * sd + odo[1] * cd,
            float(wrap(dead.theta + odo[2])),
        )
        if (i + 1) % k == 0:
            meas = true_bearings(true, landmarks) + rng.normal(0.0, sigma_b, len(landmarks))
            fix = least_squares_pose(landmarks, meas, kf.pose, measurement_sigma=sigma_b)
            assert fix.converged
            nis.append(kf.correct(fix.pose, fix.covariance).nis)
        err_kf.append(pose_error(kf.pose, true))
        err_dr.append(pose_error(dead, true))
    err_kf, err_dr = np.array(err_kf), np.array(err_dr)
    rms_kf = math.sqrt(np.mean(err_kf[:, 0] ** 2 + err_kf[:, 1] ** 2))
    rms_dr = math.sqrt(np.mean(err_dr[:, 0] ** 2 + err_dr[:, 1] ** 2))
    assert rms_dr > 0.3                     # the bias really makes dead reckoning drift
    assert rms_kf < 0.25 * rms_dr
    assert np.sqrt(np.mean(err_kf[:, 2] ** 2)) < 0.5 * np.sqrt(np.mean(err_dr[:, 2] ** 2))
    assert np.mean(nis) < 10.0               # innovations not wildly inconsistent
