"""Differential-drive dead reckoning from wheel encoders (chapter 8.4, internal position sensors).

Two incremental encoders count wheel rotation; a calibration turns counts into wheel travel [m]
and the wheel base [m] turns the difference of the two wheels' travel into a heading change.
Chapter 8.2.2 names the catch: the counts-to-distance parameter depends on tyre pressure, so a
wrong parameter is a *systematic* error that grows without bound. :func:`calibrate_counts_per_metre`
and :func:`calibrate_wheel_base` estimate the two UMBmark-style systematic parameters (per-wheel
scale, which includes the left/right diameter ratio, and the effective wheel base).

:class:`DiffDriveOdometry` integrates the pose with the exact circular-arc model and propagates
a 3x3 covariance with the usual random-error model: each wheel's travel error is zero-mean with
variance proportional to the distance that wheel rolled. Units are SI throughout (metres,
radians, seconds); angles are counter-clockwise from the world +x axis. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DiffDriveOdometry",
    "OdometryState",
    "WheelCalibration",
    "calibrate_counts_per_metre",
    "calibrate_wheel_base",
]

_TWO_PI = 2.0 * math.pi
# Below this half heading change [rad] sin(u)/u and its derivative come from their series.
_SERIES_U = 1e-3


def _wrap(angle: float) -> float:
    """Wrap ``angle`` [rad] into [-pi, pi)."""
    return (angle + math.pi) % _TWO_PI - math.pi


@dataclass(frozen=True)
class WheelCalibration:
    """Encoder-to-motion parameters of a differential drive.

    ``counts_per_metre_left`` / ``counts_per_metre_right`` [counts/m]: encoder counts per metre
    rolled by each wheel (positive: counts increase when the wheel drives forward).
    ``wheel_base_m`` [m]: effective distance between the two wheels' contact points.
    """

    counts_per_metre_left: float
    counts_per_metre_right: float
    wheel_base_m: float

    def __post_init__(self) -> None:
        for name in ("counts_per_metre_left", "counts_per_metre_right", "wheel_base_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass(frozen=True, eq=False)
class OdometryState:
    """Dead-reckoned state after an update.

    ``x``, ``y`` [m] and ``theta`` [rad, wrapped into [-pi, pi)] are the pose in the odometry
    frame; ``covariance`` is its 3x3 covariance (read-only, order x, y, theta; units m^2, m rad,
    rad^2). ``v`` [m/s] and ``omega`` [rad/s] are the mean velocities over the last step (0 after
    the initialising update), ``stamp_s`` [s] the update's time stamp and
    ``distance_travelled`` [m] the path length of the wheel-axle midpoint since initialisation.
    """

    x: float
    y: float
    theta: float
    covariance: np.ndarray
    v: float
    omega: float
    stamp_s: float
    distance_travelled: float


def _arc_step(
    theta: float, d_left: float, d_right: float, wheel_base: float
) -> tuple[float, float, float, np.ndarray, np.ndarray]:
    """Exact arc increment and its Jacobians for wheel travels ``d_left``, ``d_right`` [m].

    The midpoint moves along a circular arc of length ``d`` and heading change ``dtheta``; that is
    a straight chord of length ``d * sin(u) / u`` (``u = dtheta / 2``) at heading
    ``theta + u``, which stays well conditioned as ``dtheta -> 0``. Returns ``(dx, dy, dtheta,
    F, G)`` with ``F`` = d(pose')/d(pose) (3x3) and ``G`` = d(pose')/d(d_left, d_right) (3x2).
    """
    d = 0.5 * (d_left + d_right)
    dtheta = (d_right - d_left) / wheel_base
    u = 0.5 * dtheta
    if abs(u) < _SERIES_U:
        u2 = u * u
        s = 1.0 - u2 / 6.0 + u2 * u2 / 120.0
        ds = u * (-1.0 / 3.0 + u2 / 30.0 - u2 * u2 / 840.0)
    else:
        s = math.sin(u) / u
        ds = (u * math.cos(u) - math.sin(u)) / (u * u)
    chord = d * s
    phi = theta + u
    c, sn = math.cos(phi), math.sin(phi)
    dx, dy = chord * c, chord * sn

    half_inv_b = 0.5 / wheel_base
    dchord_dl = 0.5 * s - d * ds * half_inv_b
    dchord_dr = 0.5 * s + d * ds * half_inv_b
    f = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    g = np.array(
        [
            [dchord_dl * c + dy * half_inv_b, dchord_dr * c - dy * half_inv_b],
            [dchord_dl * sn - dx * half_inv_b, dchord_dr * sn + dx * half_inv_b],
            [-1.0 / wheel_base, 1.0 / wheel_base],
        ]
    )
    return dx, dy, dtheta, f, g


class DiffDriveOdometry:
    """Pose and covariance of a differential-drive robot from cumulative encoder counts.

    ``k_left`` / ``k_right`` [m, i.e. m^2 of variance per m rolled]: each wheel's travel error
    over a step is zero-mean with variance ``k * |d|`` for that wheel's step travel ``d`` [m].
    ``initial_pose`` (x [m], y [m], theta [rad]) and ``initial_covariance`` (3x3, default zero)
    are the state the first :meth:`update` establishes.
    """

    def __init__(
        self,
        calibration: WheelCalibration,
        k_left: float = 1e-4,
        k_right: float = 1e-4,
        initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        initial_covariance: np.ndarray | None = None,
    ) -> None:
        for name, k in (("k_left", k_left), ("k_right", k_right)):
            if not (math.isfinite(k) and k >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {k}")
        if len(initial_pose) != 3 or not all(math.isfinite(v) for v in initial_pose):
            raise ValueError(f"initial_pose must be three finite numbers, got {initial_pose}")
        p0 = np.zeros((3, 3)) if initial_covariance is None else np.array(
            initial_covariance, dtype=np.float64)
        if p0.shape != (3, 3) or not np.all(np.isfinite(p0)) or not np.allclose(p0, p0.T):
            raise ValueError("initial_covariance must be a finite symmetric 3x3 matrix")
        self.calibration = calibration
        self.k_left = float(k_left)
        self.k_right = float(k_right)
        self._x, self._y = float(initial_pose[0]), float(initial_pose[1])
        self._theta = _wrap(float(initial_pose[2]))
        self._p = 0.5 * (p0 + p0.T)
        self._last: tuple[int, int, float] | None = None
        self._distance = 0.0
        self._state: OdometryState | None = None

    @property
    def state(self) -> OdometryState | None:
        """The state after the last :meth:`update`, or None before the first one."""
        return self._state

    def update(self, left_counts: int, right_counts: int, stamp_s: float) -> OdometryState:
        """Advance with the *cumulative* encoder counts read at ``stamp_s`` [s].

        The first call only records the counts (the pose stays at the initial pose). Later calls
        difference the counts against the previous call, need a strictly later ``stamp_s`` and
        integrate one arc. Counts are unbounded integers: unwrap hardware counters first.
        """
        left, right = int(left_counts), int(right_counts)
        stamp = float(stamp_s)
        if not math.isfinite(stamp):
            raise ValueError(f"stamp must be finite, got {stamp_s}")
        if self._last is None:
            self._last = (left, right, stamp)
            self._state = self._snapshot(0.0, 0.0, stamp)
            return self._state
        last_left, last_right, last_stamp = self._last
        dt = stamp - last_stamp
        if not dt > 0.0:
            raise ValueError(f"stamp must increase: {stamp} after {last_stamp}")

        cal = self.calibration
        d_left = (left - last_left) / cal.counts_per_metre_left
        d_right = (right - last_right) / cal.counts_per_metre_right
        dx, dy, dtheta, f, g = _arc_step(self._theta, d_left, d_right, cal.wheel_base_m)
        q = np.diag([self.k_left * abs(d_left), self.k_right * abs(d_right)])
        p = f @ self._p @ f.T + g @ q @ g.T
        self._p = 0.5 * (p + p.T)
        self._x += dx
        self._y += dy
        self._theta = _wrap(self._theta + dtheta)
        d = 0.5 * (d_left + d_right)
        self._distance += abs(d)
        self._last = (left, right, stamp)
        self._state = self._snapshot(d / dt, dtheta / dt, stamp)
        return self._state

    def _snapshot(self, v: float, omega: float, stamp: float) -> OdometryState:
        cov = self._p.copy()
        cov.setflags(write=False)
        return OdometryState(self._x, self._y, self._theta, cov, v, omega, stamp, self._distance)


def calibrate_counts_per_metre(
    left_counts: int, right_counts: int, known_distance_m: float
) -> tuple[float, float]:
    """Per-wheel counts per metre [counts/m] from a straight run over ``known_distance_m`` [m].

    Procedure: mark start and end a known distance apart (several metres, so the count
    quantisation and the marking error are small relative to it), drive forward *straight*
    from mark to mark (guided along a line or steered by an external reference, not by the
    encoders, so both wheels really roll the known distance) and pass the count change of each
    encoder over the run. This captures the scale error of each wheel separately: the average
    scale and the left/right diameter ratio (UMBmark's E_d), e.g. a soft tyre that rolls on a
    smaller radius and so gives more counts per metre. Calibrate the wheel base afterwards.
    """
    if not (math.isfinite(known_distance_m) and known_distance_m > 0.0):
        raise ValueError(f"known distance must be finite and > 0, got {known_distance_m}")
    left, right = int(left_counts), int(right_counts)
    if left <= 0 or right <= 0:
        raise ValueError(
            f"a forward run needs positive counts on both wheels, got {left}, {right} "
            "(encoder counting backwards?)"
        )
    return left / known_distance_m, right / known_distance_m


def calibrate_wheel_base(
    left_counts: int,
    right_counts: int,
    calibration: WheelCalibration,
    known_rotation_rad: float,
) -> float:
    """Effective wheel base [m] from an on-the-spot rotation by ``known_rotation_rad`` [rad].

    Procedure: with the counts per metre already calibrated (``calibration``; its wheel base is
    ignored), turn the robot on the spot by a known total angle, counter-clockwise positive and
    not wrapped (e.g. one or more full turns, ``2*pi*n``, checked against a floor mark), and
    pass each encoder's count change over the turn. The heading change is
    ``(d_right - d_left) / wheel_base``, so the wheel base is the wheels' travel difference over
    the angle. This is the effective base of the contact points (UMBmark's E_b error), which
    tyre compliance and scrub make differ from the nominal axle geometry. More turns shrink the
    relative effect of the angle reference error and the count quantisation.
    """
    if not (math.isfinite(known_rotation_rad) and known_rotation_rad != 0.0):
        raise ValueError(f"known rotation must be finite and nonzero, got {known_rotation_rad}")
    d_left = int(left_counts) / calibration.counts_per_metre_left
    d_right = int(right_counts) / calibration.counts_per_metre_right
    base = (d_right - d_left) / known_rotation_rad
    if not base > 0.0:
        raise ValueError(
            f"wheel travel difference {d_right - d_left} m does not match a rotation of "
            f"{known_rotation_rad} rad (wrong sign or no rotation)"
        )
    return base
