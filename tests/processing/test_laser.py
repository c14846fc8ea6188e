"""Laser-scan geometry against ground truth from the simulated world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from processing.laser import (
    CorridorResult,
    LineSegment,
    ScannerMount,
    corridor_obstacle,
    extract_lines,
    fit_line,
    scan_to_points,
)
from sims.world import Pose2D, World, default_world

RESOLUTION = math.radians(0.5)
N_RAYS = 361  # 0 .. 180 deg
MAX_RANGE = 8.0
NOISE_M = 0.005
ROBOT = Pose2D(1.0, 1.0, 0.3)
MOUNT = ScannerMount(0.1, 0.0, 0.0)


def _simulate(world: World, robot: Pose2D, mount: ScannerMount, seed: int = 7,
              noise_m: float = NOISE_M) -> tuple[np.ndarray, np.ndarray]:
    """Noisy ranges [m] and hit segment ids of a 0..180 deg scan; scanner angle theta is
    robot-frame mount.yaw + theta - pi/2."""
    sensor = robot.compose(Pose2D(mount.x, mount.y, mount.yaw))
    theta = np.arange(N_RAYS) * RESOLUTION
    ranges, hit = world.raycast_hits(sensor, theta - math.pi / 2, MAX_RANGE)
    ranges = ranges + np.random.default_rng(seed).normal(0.0, noise_m, ranges.shape)
    return ranges, hit


def _to_world(points: np.ndarray, pose: Pose2D) -> np.ndarray:
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return np.column_stack((pose.x + c * points[:, 0] - s * points[:, 1],
                            pose.y + s * points[:, 0] + c * points[:, 1]))


def _segment_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(P, S) distances [m] from each point to each finite segment."""
    p = segments[None, :, 0:2]
    e = segments[None, :, 2:4] - segments[None, :, 0:2]
    w = points[:, None, :] - p
    s = np.clip(np.sum(w * e, axis=2) / np.sum(e * e, axis=2), 0.0, 1.0)
    return np.linalg.norm(w - s[..., None] * e, axis=2)


def _segment_angles(segments: np.ndarray) -> np.ndarray:
    return np.arctan2(segments[:, 3] - segments[:, 1], segments[:, 2] - segments[:, 0])


def _line_angle_diff(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Angle [rad] between undirected lines of directions ``a`` and ``b``."""
    return np.abs((np.asarray(a) - np.asarray(b) + math.pi / 2) % math.pi - math.pi / 2)


def _matches(line: LineSegment, pose: Pose2D, segments: np.ndarray) -> np.ndarray:
    """Mask of world segments that the robot-frame ``line`` lies on (3 cm, 2 deg)."""
    ends = _to_world(np.array([[line.x1, line.y1], [line.x2, line.y2]]), pose)
    near = np.all(_segment_distances(ends, segments) <= 0.03, axis=0)
    direction = line.alpha + math.pi / 2 + pose.yaw
    parallel = _line_angle_diff(_segment_angles(segments), direction) <= math.radians(2.0)
    return near & parallel


@pytest.fixture(scope="module")
def room_scan() -> tuple[World, np.ndarray, np.ndarray]:
    world = default_world()
    ranges, hit = _simulate(world, ROBOT, MOUNT)
    return world, ranges, hit


# --- scan_to_points -------------------------------------------------------------------------


def test_mount_yaw_convention_forward_ray_is_robot_x():
    pts = scan_to_points([1.0, 2.0, 3.0], 0.0, math.pi / 2, ScannerMount())
    np.testing.assert_allclose(pts, [[0.0, -1.0], [2.0, 0.0], [0.0, 3.0]], atol=1e-12)


def test_mount_pose_offsets_and_rotates_points():
    mount = ScannerMount(0.1, 0.2, math.pi / 2)  # forward ray looks along robot +y
    pts = scan_to_points([1.0, 1.0], math.pi / 2, math.pi / 2, mount)
    np.testing.assert_allclose(pts, [[0.1, 1.2], [-0.9, 0.2]], atol=1e-12)


def test_non_finite_and_out_of_limit_ranges_are_dropped_keeping_angles():
    ranges = [1.0, math.inf, math.nan, -math.inf, 0.05, 100.0, 2.0]
    inc = math.radians(30.0)
    pts = scan_to_points(ranges, 0.0, inc, ScannerMount(), range_min=0.1, range_max=50.0)
    assert pts.shape == (2, 2)
    np.testing.assert_allclose(pts[0], [0.0, -1.0], atol=1e-12)
    phi = 6 * inc - math.pi / 2
    np.testing.assert_allclose(pts[1], [2.0 * math.cos(phi), 2.0 * math.sin(phi)], atol=1e-12)
    limits = scan_to_points([0.1, 50.0], 0.0, inc, ScannerMount(), 0.1, 50.0)
    assert limits.shape == (2, 2)  # the limits themselves are inside


def test_empty_and_all_invalid_scans_give_no_points():
    assert scan_to_points([], 0.0, 0.01, ScannerMount()).shape == (0, 2)
    assert scan_to_points([math.nan, math.inf], 0.0, 0.01, ScannerMount()).shape == (0, 2)
    with pytest.raises(ValueError):
        scan_to_points([[1.0, 2.0]], 0.0, 0.01, ScannerMount())


def test_room_scan_points_lie_on_world_segments(room_scan):
    world, ranges, _ = room_scan
    pts = scan_to_points(ranges, 0.0, RESOLUTION, MOUNT, range_max=MAX_RANGE)
    assert len(pts) == np.isfinite(ranges).sum() > 300
    world_pts = _to_world(pts, ROBOT)
    nearest = _segment_distances(world_pts, world.segments).min(axis=1)
    assert nearest.max() <= 0.02
    # A wrong mount convention (e.g. a 90 deg error) puts most points far from any wall.
    rotated = scan_to_points(ranges, 0.0, RESOLUTION, ScannerMount(0.1, 0.0, math.pi / 2))
    far = _segment_distances(_to_world(rotated, ROBOT), world.segments).min(axis=1) > 0.02
    assert far.mean() > 0.5


# --- corridor_obstacle ----------------------------------------------------------------------


def _box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _robot_points(world: World, seed: int = 3) -> np.ndarray:
    ranges, _ = _simulate(world, Pose2D(), MOUNT, seed=seed)
    return scan_to_points(ranges, 0.0, RESOLUTION, MOUNT, range_max=MAX_RANGE)


def test_box_straight_ahead_gives_distance_and_ttc():
    world = World.from_polygons([_box(2.0, -0.2, 2.4, 0.2)])
    pts = _robot_points(world)
    res = corridor_obstacle(pts, half_width_m=0.3, speed_m_s=0.5, front_offset_m=0.25)
    assert isinstance(res, CorridorResult)
    assert res.distance_m == pytest.approx(1.75, abs=0.01)
    assert res.time_to_collision_s == pytest.approx(res.distance_m / 0.5, rel=1e-12)
    assert res.point is not None
    assert res.point[0] == pytest.approx(2.0, abs=0.01) and abs(res.point[1]) <= 0.3


def test_obstacle_just_outside_corridor_is_ignored():
    outside = World.from_polygons([_box(1.0, 0.32, 1.4, 0.6), _box(1.0, -0.6, 1.4, -0.32)])
    res = corridor_obstacle(_robot_points(outside), half_width_m=0.3, speed_m_s=0.5)
    assert res == CorridorResult(math.inf, math.inf, None)
    # The same boxes with a farther one ahead: the farther one inside the corridor wins.
    both = World.from_polygons([_box(1.0, 0.32, 1.4, 0.6), _box(3.0, -0.5, 3.5, 0.5)])
    res = corridor_obstacle(_robot_points(both), half_width_m=0.3, speed_m_s=0.5)
    assert res.distance_m == pytest.approx(3.0, abs=0.01)
    # Widening the corridor lets the near box in.
    res = corridor_obstacle(_robot_points(both), half_width_m=0.4, speed_m_s=0.5)
    assert res.point is not None and 0.32 - 0.01 <= res.point[1] <= 0.4
    assert res.distance_m == pytest.approx(1.0, abs=0.02)  # the minimum of noisy points


def test_nothing_ahead_gives_inf():
    empty = World.from_polygons([])
    pts = _robot_points(empty)
    assert pts.shape == (0, 2)
    assert corridor_obstacle(pts, 0.3, 1.0) == CorridorResult(math.inf, math.inf, None)


def test_points_behind_front_beyond_lookahead_and_standing_still():
    pts = np.array([[-0.5, 0.0], [0.1, 0.0], [2.0, 0.1], [1.2, 0.5]])
    res = corridor_obstacle(pts, 0.3, 1.0, front_offset_m=0.2)
    assert res.distance_m == pytest.approx(1.8) and res.point == (2.0, 0.1)
    assert corridor_obstacle(pts, 0.3, 1.0, max_lookahead_m=1.5, front_offset_m=0.2).point is None
    still = corridor_obstacle(pts, 0.3, 0.0)
    assert still.distance_m == pytest.approx(0.1) and still.time_to_collision_s == math.inf
    assert corridor_obstacle(pts, 0.3, -0.5).time_to_collision_s == math.inf


# --- line extraction ------------------------------------------------------------------------


def test_fit_line_normal_form_and_endpoints():
    x = np.linspace(-1.0, 1.0, 21)
    line = fit_line(np.column_stack((x, np.full_like(x, -2.0))))
    assert line.alpha == pytest.approx(-math.pi / 2) and line.r == pytest.approx(2.0)
    assert (line.x1, line.y1, line.x2, line.y2) == pytest.approx((-1.0, -2.0, 1.0, -2.0))
    assert line.n_points == 21 and line.rms_m == pytest.approx(0.0, abs=1e-12)
    # Reversed order flips the endpoints, not the line.
    back = fit_line(np.column_stack((x[::-1], np.full_like(x, -2.0))))
    assert (back.x1, back.x2) == pytest.approx((1.0, -1.0)) and back.r == pytest.approx(2.0)


def test_l_shape_splits_at_the_corner():
    rng = np.random.default_rng(0)
    a = np.column_stack((np.linspace(2.0, 0.0, 40, endpoint=False), np.full(40, 1.0)))
    b = np.column_stack((np.zeros(41), np.linspace(1.0, 3.0, 41)))
    pts = np.vstack((a, b)) + rng.normal(0.0, 0.003, (81, 2))
    lines = extract_lines(pts)
    assert len(lines) == 2
    assert _line_angle_diff(lines[0].alpha, math.pi / 2) < math.radians(1.0)
    assert lines[0].r == pytest.approx(1.0, abs=0.01)
    assert _line_angle_diff(lines[1].alpha, 0.0) < math.radians(1.0)
    assert lines[1].r == pytest.approx(0.0, abs=0.01)
    assert all(line.rms_m < 0.006 for line in lines)


def test_gap_breaks_collinear_pieces_and_a_spike_is_merged_over():
    x = np.concatenate((np.linspace(0.0, 1.0, 30), np.linspace(2.0, 3.0, 30)))
    pts = np.column_stack((x, np.full_like(x, 1.0)))
    lines = extract_lines(pts)
    assert len(lines) == 2  # the 1 m gap is not bridged
    assert lines[0].x2 == pytest.approx(1.0) and lines[1].x1 == pytest.approx(2.0)

    x = np.linspace(0.0, 2.0, 101)
    pts = np.column_stack((x, np.full_like(x, 1.0)))
    pts[50, 1] += 0.08  # a single spurious return splits the chord...
    lines = extract_lines(pts)
    assert len(lines) == 1  # ...and the two collinear halves are merged again
    line = lines[0]
    assert line.n_points == 100 and line.rms_m < 1e-9
    assert (line.x1, line.x2, line.r) == pytest.approx((0.0, 2.0, 1.0))


def test_too_few_points_give_no_lines():
    assert extract_lines(np.zeros((0, 2))) == []
    assert extract_lines([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]) == []


def test_room_lines_match_world_walls(room_scan):
    world, ranges, hit = room_scan
    pts = scan_to_points(ranges, 0.0, RESOLUTION, MOUNT, range_max=MAX_RANGE)
    lines = extract_lines(pts)
    long_lines = [line for line in lines if line.length_m > 0.5]
    assert len(long_lines) >= 4
    for line in long_lines:
        assert _matches(line, ROBOT, world.segments).any(), line
        assert line.rms_m < 0.01

    # Room walls (the first four segments) seen by at least 20 consecutive rays.
    visible = {}
    for wall in range(4):
        run = best = 0
        for on in hit == wall:
            run = run + 1 if on else 0
            best = max(best, run)
        if best >= 20:
            visible[wall] = best
    assert set(visible) == {0, 1, 2}  # bottom, right, top; the left wall is behind
    for wall, rays in visible.items():
        found = [line for line in long_lines if _matches(line, ROBOT, world.segments)[wall]]
        assert found, f"wall {wall} not found"
        # The matching segments cover most of the longest run of rays on that wall.
        sensor = ROBOT.compose(Pose2D(MOUNT.x, MOUNT.y, MOUNT.yaw))
        on = np.flatnonzero(hit == wall)
        theta = on * RESOLUTION - math.pi / 2 + sensor.yaw
        ends = np.column_stack((sensor.x + ranges[on] * np.cos(theta),
                                sensor.y + ranges[on] * np.sin(theta)))
        steps = np.flatnonzero(np.diff(on) != 1)
        runs = np.split(ends, steps + 1)
        longest = max(runs, key=len)
        assert len(longest) == rays
        extent = float(np.linalg.norm(longest[-1] - longest[0]))
        assert max(line.length_m for line in found) >= 0.9 * extent
