"""Differential-drive odometry against the scripted ground truth of the simulated world."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from processing.odometry import (
    DiffDriveOdometry,
    OdometryState,
    WheelCalibration,
    _arc_step,
    calibrate_counts_per_metre,
    calibrate_wheel_base,
)
from sims.world import Pose2D, ScriptedPath, default_world, wrap_angle

NOMINAL_CPM = 4000.0  # counts/m of a correctly inflated tyre
TRUE_CPM_LEFT = NOMINAL_CPM
TRUE_CPM_RIGHT = NOMINAL_CPM * 1.02  # under-inflated right tyre: smaller radius, more counts/m
WHEEL_BASE = 0.35  # m
RATE_HZ = 50.0

Counts = list[tuple[int, int, float]]


def simulate_counts(
    pose_at: Callable[[float], Pose2D],
    duration_s: float,
    cpm_left: float = TRUE_CPM_LEFT,
    cpm_right: float = TRUE_CPM_RIGHT,
    wheel_base_m: float = WHEEL_BASE,
    slip_k: float = 0.0,
    rng: np.random.Generator | None = None,
    start_counts: tuple[int, int] = (0, 0),
) -> Counts:
    """Cumulative (left, right, stamp) encoder readings at ~50 Hz along a ground-truth path.

    Each step's pose change is turned into the arc that joins the two poses (heading change
    ``dth``, midpoint arc length ``d``), then into wheel arcs ``d -/+ dth * B / 2`` and counts
    with the *true* counts per metre. The counts are accumulated as floats and rounded on
    output, so the rounding never accumulates. ``slip_k`` [m] adds zero-mean Gaussian slip with
    variance ``slip_k * |wheel arc|`` per step to each wheel (the model the odometry assumes).
    """
    n = max(1, math.ceil(duration_s * RATE_HZ - 1e-9))
    acc = [float(start_counts[0]), float(start_counts[1])]
    cpm = (cpm_left, cpm_right)
    out: Counts = [(start_counts[0], start_counts[1], 0.0)]
    prev = pose_at(0.0)
    for t in np.linspace(0.0, duration_s, n + 1)[1:]:
        pose = pose_at(float(t))
        dth = wrap_angle(pose.yaw - prev.yaw)
        u = 0.5 * dth
        sinc = 1.0 if abs(u) < 1e-12 else math.sin(u) / u
        phi = prev.yaw + u
        d = ((pose.x - prev.x) * math.cos(phi) + (pose.y - prev.y) * math.sin(phi)) / sinc
        for i, arc in enumerate((d - dth * wheel_base_m / 2, d + dth * wheel_base_m / 2)):
            if rng is not None and slip_k > 0.0:
                arc += rng.normal(0.0, math.sqrt(slip_k * abs(arc)))
            acc[i] += arc * cpm[i]
        out.append((round(acc[0]), round(acc[1]), float(t)))
        prev = pose
    return out


def run(odo: DiffDriveOdometry, counts: Counts) -> list[OdometryState]:
    return [odo.update(left, right, t) for left, right, t in counts]


def final_error(state: OdometryState, truth: Pose2D) -> tuple[float, float]:
    """(position error [m], absolute heading error [rad])."""
    return (math.hypot(state.x - truth.x, state.y - truth.y),
            abs(wrap_angle(state.theta - truth.yaw)))


def odometry_at(pose: Pose2D, calibration: WheelCalibration, k: float = 1e-4) -> DiffDriveOdometry:
    return DiffDriveOdometry(calibration, k, k, initial_pose=(pose.x, pose.y, pose.yaw))


def default_path() -> ScriptedPath:
    path = default_world().path
    assert path is not None
    return path


def loop_error(calibration: WheelCalibration, duration_s: float = 60.0,
               wheel_base_true: float = WHEEL_BASE) -> tuple[float, float]:
    path = default_path()
    counts = simulate_counts(path.pose, duration_s, wheel_base_m=wheel_base_true)
    states = run(odometry_at(path.pose(0.0), calibration), counts)
    return final_error(states[-1], path.pose(duration_s))


TRUE_CALIBRATION = WheelCalibration(TRUE_CPM_LEFT, TRUE_CPM_RIGHT, WHEEL_BASE)


# --- elementary motions ----------------------------------------------------------------------

def test_first_update_initialises_without_moving():
    odo = DiffDriveOdometry(TRUE_CALIBRATION)
    assert odo.state is None
    s = odo.update(123_456, -7_890, 5.0)   # counters need not start at zero
    assert (s.x, s.y, s.theta, s.v, s.omega, s.distance_travelled) == (0, 0, 0, 0, 0, 0)
    assert s.stamp_s == 5.0 and odo.state is s
    assert np.array_equal(s.covariance, np.zeros((3, 3)))
    s = odo.update(123_456, -7_890, 5.02)  # no count change: still at rest
    assert (s.x, s.y, s.theta) == (0, 0, 0)
    assert np.array_equal(s.covariance, np.zeros((3, 3)))

    start = DiffDriveOdometry(TRUE_CALIBRATION, initial_pose=(1.0, 2.0, 0.5)).update(9, 9, 0.0)
    assert (start.x, start.y, start.theta) == (1.0, 2.0, 0.5)


def test_straight_motion_changes_x_only():
    cal = WheelCalibration(4000.0, 4080.0, WHEEL_BASE)
    odo = DiffDriveOdometry(cal)
    odo.update(100, 200, 0.0)
    for i in range(1, 11):   # 0.1 m per wheel per 0.1 s
        s = odo.update(100 + 400 * i, 200 + 408 * i, 0.1 * i)
    assert s.x == pytest.approx(1.0, abs=1e-12)
    assert s.y == 0.0 and s.theta == 0.0 and s.omega == 0.0
    assert s.v == pytest.approx(1.0)
    assert s.distance_travelled == pytest.approx(1.0)
    back = odo.update(100, 200, 1.1)   # all the way back in one step
    assert back.x == pytest.approx(0.0, abs=1e-12) and back.y == 0.0
    assert back.v == pytest.approx(-10.0) and back.distance_travelled == pytest.approx(2.0)


def test_pure_rotation_changes_theta_only():
    odo = DiffDriveOdometry(TRUE_CALIBRATION, initial_pose=(0.5, -0.25, 0.0))
    odo.update(0, 0, 0.0)
    arc = 0.25 * math.pi * WHEEL_BASE / 2   # each wheel's arc for a 45 deg turn
    s = odo.update(round(-arc * TRUE_CPM_LEFT), round(arc * TRUE_CPM_RIGHT), 0.5)
    assert (s.x, s.y) == (0.5, -0.25)
    assert s.theta == pytest.approx(math.pi / 4, abs=2e-3)   # count rounding only
    assert s.omega == pytest.approx(s.theta / 0.5) and s.v == pytest.approx(0.0, abs=1e-3)
    assert s.covariance[2, 2] > 0.0


def test_exact_arc_is_exact_for_large_steps():
    # Both wheels on a circle of radius 1 m about (0, 1): a quarter circle in one step.
    cal = WheelCalibration(1e6, 1e6, 0.5)
    odo = DiffDriveOdometry(cal)
    odo.update(0, 0, 0.0)
    left, right = (1.0 - 0.25) * math.pi / 2, (1.0 + 0.25) * math.pi / 2
    s = odo.update(round(left * 1e6), round(right * 1e6), 1.0)
    assert (s.x, s.y, s.theta) == pytest.approx((1.0, 1.0, math.pi / 2), abs=1e-5)
    for k in range(2, 5):   # three more quarters close the circle
        s = odo.update(round(k * left * 1e6), round(k * right * 1e6), float(k))
    assert (s.x, s.y, s.theta) == pytest.approx((0.0, 0.0, 0.0), abs=1e-5)


@pytest.mark.parametrize(
    ("theta", "d_left", "d_right"),
    [(0.3, 0.10, 0.12), (-2.0, 0.05, 0.05), (1.0, -0.08, 0.08), (3.0, 0.2, -0.3),
     (0.7, 0.1, 0.1 + 1e-5)],
)
def test_jacobians_match_finite_differences(theta, d_left, d_right):
    def step(v: np.ndarray) -> np.ndarray:
        dx, dy, dth, _, _ = _arc_step(v[2], v[3], v[4], WHEEL_BASE)
        return np.array([v[0] + dx, v[1] + dy, v[2] + dth])

    v0 = np.array([0.4, -1.2, theta, d_left, d_right])
    _, _, _, f, g = _arc_step(theta, d_left, d_right, WHEEL_BASE)
    h = 1e-6
    numeric = np.column_stack(
        [(step(v0 + h * e) - step(v0 - h * e)) / (2 * h) for e in np.eye(5)]
    )
    np.testing.assert_allclose(f, numeric[:, :3], atol=1e-8)
    np.testing.assert_allclose(g, numeric[:, 3:], atol=1e-8)


# --- against the world's ground truth --------------------------------------------------------

def test_correct_calibration_tracks_default_loop():
    pos_err, head_err = loop_error(TRUE_CALIBRATION)
    assert pos_err < 0.02
    assert head_err < math.radians(1.0)


@pytest.mark.parametrize("wheel_base_true", [WHEEL_BASE, 0.362])
def test_calibration_fault_then_recalibration(wheel_base_true):
    truth = WheelCalibration(TRUE_CPM_LEFT, TRUE_CPM_RIGHT, wheel_base_true)
    good_err, _ = loop_error(truth, wheel_base_true=wheel_base_true)
    nominal = WheelCalibration(NOMINAL_CPM, NOMINAL_CPM, WHEEL_BASE)
    fault_err, fault_head = loop_error(nominal, wheel_base_true=wheel_base_true)
    assert fault_err > 0.2 and fault_err > 10 * max(good_err, 1e-3)
    assert fault_head > math.radians(5.0)

    # UMBmark-style calibration runs, simulated with the same faulty hardware.
    straight = ScriptedPath([(0.0, 0.0), (5.0, 0.0)], speed_m_s=0.25)
    run_counts = simulate_counts(straight.pose, 20.0, wheel_base_m=wheel_base_true)
    assert straight.pose(20.0) == Pose2D(5.0, 0.0, 0.0)
    cpm_left, cpm_right = calibrate_counts_per_metre(run_counts[-1][0], run_counts[-1][1], 5.0)
    assert cpm_left == pytest.approx(TRUE_CPM_LEFT, rel=1e-4)
    assert cpm_right == pytest.approx(TRUE_CPM_RIGHT, rel=1e-4)

    def spin(t: float) -> Pose2D:
        return Pose2D(0.0, 0.0, wrap_angle(0.4 * t))

    spin_counts = simulate_counts(spin, 2 * math.pi / 0.4, wheel_base_m=wheel_base_true)
    scale_only = WheelCalibration(cpm_left, cpm_right, WHEEL_BASE)
    base = calibrate_wheel_base(spin_counts[-1][0], spin_counts[-1][1], scale_only, 2 * math.pi)
    assert base == pytest.approx(wheel_base_true, rel=1e-3)

    fixed_err, fixed_head = loop_error(WheelCalibration(cpm_left, cpm_right, base),
                                       wheel_base_true=wheel_base_true)
    assert fixed_err < 0.02 and fixed_head < math.radians(1.0)
    assert fixed_err < fault_err / 10


# --- covariance ------------------------------------------------------------------------------

def test_covariance_symmetric_psd_and_growing():
    # Out 3 m, turn, back 3 m, turn: the position error of a heading error made on the way out
    # is undone on the way back, so only the heading variance must grow on the whole loop.
    path = ScriptedPath([(0.0, 0.0), (3.0, 0.0)], speed_m_s=0.2, yaw_rate_rad_s=0.5)
    states = run(odometry_at(path.pose(0.0), TRUE_CALIBRATION), simulate_counts(path.pose, 40.0))
    covs = np.array([s.covariance for s in states])
    dist = np.array([s.distance_travelled for s in states])
    assert np.array_equal(covs, covs.transpose(0, 2, 1))
    assert np.linalg.eigvalsh(covs).min() > -1e-12
    assert np.all(np.diff(covs[:, 2, 2]) >= 0.0)
    # Count quantisation in the on-the-spot turns adds a little |midpoint travel| (~0.25 %).
    assert np.all(np.diff(dist) >= 0.0) and dist[-1] == pytest.approx(6.0, rel=5e-3)

    trace = np.trace(covs, axis1=1, axis2=2)
    outbound = slice(1, int(15.0 * RATE_HZ))   # the first leg takes 15 s
    assert np.all(np.diff(trace[outbound]) > 0.0)
    assert np.all(np.diff(dist[outbound]) > 0.0)
    assert trace[-1] > trace[int(15.0 * RATE_HZ)] > 0.0
    with pytest.raises(ValueError, match="read-only"):
        states[-1].covariance[0, 0] = 1.0


def test_three_sigma_covers_error_with_count_slips():
    k = 1e-4   # m: 1 cm standard deviation per metre rolled by a wheel
    path = default_path()
    truth = path.pose(60.0)
    counts = simulate_counts(path.pose, 60.0, slip_k=k, rng=np.random.default_rng(20240617))
    s = run(odometry_at(path.pose(0.0), TRUE_CALIBRATION, k), counts)[-1]
    e = np.array([s.x - truth.x, s.y - truth.y, wrap_angle(s.theta - truth.yaw)])
    assert np.linalg.norm(e[:2]) > 0.02   # the slips matter against the noiseless case
    assert e[:2] @ np.linalg.solve(s.covariance[:2, :2], e[:2]) < 3.0**2
    assert abs(e[2]) < 3.0 * math.sqrt(s.covariance[2, 2])


def test_covariance_is_consistent_over_many_runs():
    # Normalised estimation error squared: mean 3 for a consistent 3-D estimate.
    k = 1e-4
    path = default_path()
    truth = path.pose(30.0)
    rng = np.random.default_rng(7)
    nees = []
    for _ in range(25):
        counts = simulate_counts(path.pose, 30.0, slip_k=k, rng=rng)
        s = run(odometry_at(path.pose(0.0), TRUE_CALIBRATION, k), counts)[-1]
        e = np.array([s.x - truth.x, s.y - truth.y, wrap_angle(s.theta - truth.yaw)])
        nees.append(e @ np.linalg.solve(s.covariance, e))
    assert 1.8 < float(np.mean(nees)) < 4.5
    assert sum(n > 14.2 for n in nees) <= 1   # chi-square(3) 99.7 % quantile


# --- calibration and validation --------------------------------------------------------------

def test_calibration_functions_validate():
    assert calibrate_counts_per_metre(20_000, 20_400, 5.0) == (4000.0, 4080.0)
    with pytest.raises(ValueError):
        calibrate_counts_per_metre(20_000, -20_400, 5.0)
    with pytest.raises(ValueError):
        calibrate_counts_per_metre(20_000, 20_400, 0.0)
    cal = WheelCalibration(4000.0, 4000.0, 1.0)
    assert calibrate_wheel_base(-2000, 2000, cal, 2.0) == pytest.approx(0.5)
    assert calibrate_wheel_base(2000, -2000, cal, -2.0) == pytest.approx(0.5)   # clockwise
    with pytest.raises(ValueError):
        calibrate_wheel_base(-2000, 2000, cal, -2.0)
    with pytest.raises(ValueError):
        calibrate_wheel_base(-2000, 2000, cal, 0.0)


def test_rejects_bad_parameters_and_stamps():
    with pytest.raises(ValueError):
        WheelCalibration(0.0, 4000.0, 0.3)
    with pytest.raises(ValueError):
        WheelCalibration(4000.0, 4000.0, math.nan)
    with pytest.raises(ValueError):
        DiffDriveOdometry(TRUE_CALIBRATION, k_left=-1.0)
    with pytest.raises(ValueError):
        DiffDriveOdometry(TRUE_CALIBRATION, initial_covariance=np.ones((2, 2)))
    odo = DiffDriveOdometry(TRUE_CALIBRATION)
    odo.update(0, 0, 1.0)
    with pytest.raises(ValueError):
        odo.update(10, 10, 1.0)
    with pytest.raises(ValueError):
        odo.update(10, 10, math.inf)
    assert odo.update(10, 10, 1.5).x > 0.0   # a rejected reading leaves the state usable
