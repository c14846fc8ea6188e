"""Lucas-Kanade flow, focus of expansion and time to contact against known motion.

Synthetic images: a band-limited random texture shifted by an exact (Fourier) sub-pixel shift;
a straight edge (the aperture problem) and a corner. Rendered scenes: ``sims.video.camera``
frames of a textured wall (192 x 144 square sites, 6 mm lens, fx = fy = 180 px, 1 m above the
floor, 50 dB noise, 8-bit), with the truth from the motion field of every pixel's wall point for
the known camera motion (:func:`processing.flow.motion_field`); and the built-in room as the
flow worker sees it (768 x 576, shrunk to 384 x 288), the truth the range along the heading.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from processing.flow import (
    FLOW_FULL,
    FLOW_NONE,
    FLOW_NORMAL,
    TAU_FEW_VECTORS,
    TAU_NO_FOE,
    TAU_OK,
    flow_grid,
    flow_near,
    flow_vectors,
    focus_of_expansion,
    lucas_kanade,
    motion_field,
    time_to_contact,
    time_to_contact_ahead,
)
from processing.workers.camera_inputs import downscale
from sims.video.camera import CameraModel, Lens, SensorGeometry
from sims.video.scene import Appearance, Material, default_appearance
from sims.world import DEFAULT_LOOP, Pose2D, ScriptedPath, World, default_world

FRAME_S = 0.04


# -- synthetic images ------------------------------------------------------------------------

def shifted_texture(n: int, dx: float, dy: float, seed: int = 1, blur_px: float = 1.5,
                    noise: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A periodic band-limited texture (n x n, float32 around 0.5) and the same texture moved
    by (dx, dy) px (content at x appears at x + dx), by a phase shift: exact sub-pixel motion.
    """
    rng = np.random.default_rng(seed)
    spectrum = np.fft.fft2(rng.standard_normal((n, n)))
    ky = np.fft.fftfreq(n)[:, None]
    kx = np.fft.fftfreq(n)[None, :]
    spectrum *= np.exp(-2.0 * (math.pi * blur_px) ** 2 * (kx * kx + ky * ky))
    images = []
    for sx, sy in ((0.0, 0.0), (dx, dy)):
        img = np.real(np.fft.ifft2(spectrum * np.exp(-2j * math.pi * (kx * sx + ky * sy))))
        img = 0.5 + 0.15 * img / img.std() + noise * rng.standard_normal((n, n))
        images.append(img.astype(np.float32))
    return images[0], images[1]


@pytest.mark.parametrize(("dx", "dy", "levels"), [(0.3, -0.7, 0), (3.4, 2.2, 3),
                                                  (-6.3, 4.8, 3)])
def test_recovers_subpixel_shifts(dx: float, dy: float, levels: int) -> None:
    """Sub-pixel accuracy: where the whole window and its match lie inside both images the
    end-point error has a median below 0.02 px and a maximum below 0.07 px; over every pixel
    whose match stays in the image (windows partly outside included) the 99th percentile is
    below 0.1 px, and all of them report full flow. Shifts beyond the window need the
    pyramid."""
    prev, nxt = shifted_texture(96, dx, dy, noise=0.002)
    vx, vy, valid = lucas_kanade(prev, nxt, 15, levels=levels)
    cols, rows = np.meshgrid(np.arange(96), np.arange(96))
    err = np.hypot(vx - dx, vy - dy)

    def inside(margin: int) -> np.ndarray:
        lo, hi = margin, 95 - margin
        return ((cols + dx >= lo) & (cols + dx <= hi) & (rows + dy >= lo) & (rows + dy <= hi)
                & (cols >= lo) & (cols <= hi) & (rows >= lo) & (rows <= hi))

    stays = inside(0)
    assert np.all(valid[stays] == FLOW_FULL)
    assert np.percentile(err[stays], 99) < 0.1
    whole = inside(7)
    assert np.median(err[whole]) < 0.02
    assert err[whole].max() < 0.07


def test_stride_samples_the_dense_solution() -> None:
    """With a stride the same windows are solved at the grid points only: away from the
    border (where the grid's windows are clipped instead of reflected) the results agree with
    the dense field within 0.01 px."""
    prev, nxt = shifted_texture(96, 1.7, -2.4, noise=0.002)
    dense = lucas_kanade(prev, nxt, 11, levels=2)
    gx, gy = flow_grid(prev.shape, 6)
    vx, vy, valid = lucas_kanade(prev, nxt, 11, stride=6, levels=2)
    assert vx.shape == (len(gy), len(gx))
    inner = (slice(2, -2), slice(2, -2))
    assert np.all(valid[inner] == dense[2][np.ix_(gy, gx)][inner])
    assert np.max(np.abs(vx - dense[0][np.ix_(gy, gx)])[inner]) < 0.01
    assert np.max(np.abs(vy - dense[1][np.ix_(gy, gx)])[inner]) < 0.01


def edge_images(shape: tuple[int, int], normal_deg: float, shift: tuple[float, float],
                corner: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A smooth straight edge (tanh profile, 2 px wide) across the middle, normal at
    ``normal_deg``, moved by ``shift``; ``corner`` keeps only the half-plane of one more
    edge at right angles (an L corner in the middle). Light noise."""
    rng = np.random.default_rng(4)
    rows, cols = shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    n = np.array([math.cos(math.radians(normal_deg)), math.sin(math.radians(normal_deg))])
    out = []
    for sx, sy in ((0.0, 0.0), shift):
        u = (x - sx - cols / 2) * n[0] + (y - sy - rows / 2) * n[1]
        img = 0.5 + 0.3 * np.tanh(u / 2.0)
        if corner:
            w = -(x - sx - cols / 2) * n[1] + (y - sy - rows / 2) * n[0]
            img = 0.2 + (img - 0.2) * 0.5 * (1.0 + np.tanh(w / 2.0))
        out.append((img + 0.001 * rng.standard_normal(shape)).astype(np.float32))
    return out[0], out[1]


def test_aperture_problem_gives_flagged_normal_flow_on_a_straight_edge() -> None:
    """A straight edge moved by (0.6, 0.4) px: along the edge the motion is invisible. Windows
    on the edge are flagged FLOW_NORMAL and give the normal flow, the motion's component along
    the edge normal (within 0.02 px); windows off it see nothing (FLOW_NONE, NaN)."""
    shift = (0.6, 0.4)
    prev, nxt = edge_images((64, 64), 30.0, shift)
    vx, vy, valid = lucas_kanade(prev, nxt, 9, levels=0)
    n = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    expect = float(np.dot(shift, n)) * n
    y, x = np.mgrid[0:64, 0:64]
    u = (x - 32) * n[0] + (y - 32) * n[1]
    on_edge = (np.abs(u) < 3) & (x > 8) & (x < 56) & (y > 8) & (y < 56)
    assert np.all(valid[on_edge] == FLOW_NORMAL)
    assert np.max(np.abs(vx[on_edge] - expect[0])) < 0.02
    assert np.max(np.abs(vy[on_edge] - expect[1])) < 0.02
    # The along-edge component is zero: the normal flow is parallel to the gradient.
    along = -vx[on_edge] * n[1] + vy[on_edge] * n[0]
    assert np.max(np.abs(along)) < 0.01
    far = np.abs(u) > 16
    assert np.all(valid[far] == FLOW_NONE)
    assert np.all(np.isnan(vx[far]) & np.isnan(vy[far]))


def test_a_corner_removes_the_aperture_problem() -> None:
    """At an L corner the window sees two gradient directions: full flow, the true motion."""
    shift = (0.6, 0.4)
    prev, nxt = edge_images((64, 64), 30.0, shift, corner=True)
    vx, vy, valid = lucas_kanade(prev, nxt, 9, levels=0)
    assert valid[32, 32] == FLOW_FULL
    assert vx[32, 32] == pytest.approx(shift[0], abs=0.03)
    assert vy[32, 32] == pytest.approx(shift[1], abs=0.03)


def test_rejects_bad_arguments() -> None:
    a = np.zeros((20, 20), np.float32)
    with pytest.raises(ValueError):
        lucas_kanade(a, a, 8)
    with pytest.raises(ValueError):
        lucas_kanade(a, np.zeros((20, 21), np.float32), 7)
    with pytest.raises(ValueError):
        lucas_kanade(a, a, 7, iterations=0)


# -- FOE and TTC on synthetic vectors --------------------------------------------------------

def expansion(foe: tuple[float, float], rate: float, n: int = 400, seed: int = 2
              ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    points = rng.uniform([0, 0], [320, 240], (n, 2))
    return points, rate * (points - np.asarray(foe))


def test_focus_of_expansion_is_robust_to_outliers() -> None:
    """30 % of the vectors random, the rest with 0.02 px noise: the FOE within 0.3 px."""
    rng = np.random.default_rng(3)
    points, flows = expansion((140.0, 110.0), 0.01)
    flows += 0.02 * rng.standard_normal(flows.shape)
    bad = rng.random(len(flows)) < 0.3
    flows[bad] = rng.normal(0.0, 2.0, (np.count_nonzero(bad), 2))
    x, y, residual = focus_of_expansion(points, flows)
    assert math.hypot(x - 140.0, y - 110.0) < 0.3
    assert residual < 5.0
    # Plain least squares (no reweighting) is thrown far off by them.
    x0, y0, _ = focus_of_expansion(points, flows, iterations=0)
    assert math.hypot(x0 - 140.0, y0 - 110.0) > 3.0


def test_focus_of_expansion_is_undefined_for_parallel_flow() -> None:
    points = np.random.default_rng(0).uniform(0, 100, (50, 2))
    flows = np.tile([1.5, 0.2], (50, 1))
    assert all(math.isnan(v) for v in focus_of_expansion(points, flows))
    assert all(math.isnan(v) for v in focus_of_expansion(points[:1], flows[:1]))


def test_time_to_contact_of_an_expanding_field() -> None:
    """Rate 0.02 per frame at 25 frames/s is tau = 2 s; a contracting field gives a negative
    tau; no expansion +inf; no vectors NaN."""
    points, flows = expansion((150.0, 100.0), 0.02)
    assert time_to_contact(points, flows, (150.0, 100.0), FRAME_S) == pytest.approx(2.0)
    assert time_to_contact(points, flows, (150.0, 100.0), FRAME_S,
                           planar=False) == pytest.approx(2.0)
    assert time_to_contact(points, -flows, (150.0, 100.0), FRAME_S) == pytest.approx(-2.0)
    assert time_to_contact(points, 0 * flows, (150.0, 100.0), FRAME_S) == math.inf
    assert math.isnan(time_to_contact(points[:0], flows[:0], (150.0, 100.0), FRAME_S))
    assert math.isnan(time_to_contact(points, flows, (math.nan, 1.0), FRAME_S))


def test_time_to_contact_of_a_slanted_plane_is_taken_at_the_foe() -> None:
    """The rate varies across the image (a wall seen at a slant): the planar model gives the
    tau of the point the camera heads for, a single rate does not."""
    points, _ = expansion((60.0, 100.0), 0.0)
    d = points - np.array([60.0, 100.0])
    rate = 0.02 * (1.0 + 0.002 * d[:, 0])           # 1 / depth linear in the image
    flows = rate[:, None] * d
    assert time_to_contact(points, flows, (60.0, 100.0), FRAME_S) == pytest.approx(2.0)
    constant = time_to_contact(points, flows, (60.0, 100.0), FRAME_S, planar=False)
    assert abs(constant - 2.0) > 0.2


# -- rendered scenes -------------------------------------------------------------------------

SENSOR = SensorGeometry(192, 144, 6.4, 4.8)
PLAIN = Material((0.5, 0.5, 0.5), contrast=0.0)
LOOK = Appearance(materials=(Material((0.62, 0.60, 0.55), contrast=0.35, stripes=0.2, seed=3),),
                  floor=PLAIN, ceiling=PLAIN, texel_m=0.002)


def camera(yaw: float = 0.0) -> CameraModel:
    return CameraModel(sensor=SENSOR, lens=Lens(6.0), height_m=1.0, mount=Pose2D(0.0, 0.0, yaw))


def depth_map(cam: CameraModel, world: World, t: float, points: np.ndarray) -> np.ndarray:
    """Depth z [m] in the camera frame of the wall point each pixel (N, 2) sees (a level,
    undistorted camera: the ray's horizontal range by ray casting, NaN off the wall)."""
    x = (points[:, 0] - cam.principal_point[0]) / cam.fx
    y = (points[:, 1] - cam.principal_point[1]) / cam.fy
    ranges = world.raycast(world.sensor_pose(cam.mount, t), np.arctan2(-x, 1.0), math.inf)
    z = ranges / np.sqrt(1.0 + x * x)
    height = cam.height_m - y * z
    return np.where((height >= 0) & (height <= LOOK.wall_height_m), z, np.nan)


def relative_motion(cam0: CameraModel, cam1: CameraModel, world: World, t0: float,
                    t1: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): X_cam1 = R X_cam0 + t."""
    r0, p0 = cam0.world_to_camera(world, t0)
    r1, p1 = cam1.world_to_camera(world, t1)
    rot = r1 @ r0.T
    return rot, p1 - rot @ p0


def grey(cam: CameraModel, world: World, t: float, rng: np.random.Generator) -> np.ndarray:
    g = cv2.cvtColor(cam.render(world, LOOK, t), cv2.COLOR_RGB2GRAY)
    g += np.float32(10 ** (-50 / 20)) * rng.standard_normal(g.shape, np.float32)
    return np.clip(np.rint(g * 255.0), 0, 255).astype(np.uint8)


def approach_world() -> World:
    """A wall 1.5 m ahead of the start, driven at 0.5 m/s."""
    return World([[1.5, -3.0, 1.5, 3.0]], path=ScriptedPath([(0.0, 0.0), (1.4, 0.0)], 0.5))


def score(cam0: CameraModel, cam1: CameraModel, world: World, t0: float, t1: float,
          stride: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points, estimated flows, true flows, end-point errors) over the full-flow grid points
    that see the wall."""
    rng = np.random.default_rng(5)
    prev, nxt = grey(cam0, world, t0, rng), grey(cam1, world, t1, rng)
    vx, vy, valid = lucas_kanade(prev, nxt, 15, stride=stride, levels=3)
    points, flows = flow_vectors(vx, vy, valid, stride)
    rot, trans = relative_motion(cam0, cam1, world, t0, t1)
    truth = motion_field(points, depth_map(cam0, world, t0, points), cam0.intrinsic_matrix(),
                         rot, trans)
    ok = np.isfinite(truth).all(axis=1)
    assert np.count_nonzero(ok) > 0.9 * valid.size
    err = np.hypot(*(flows[ok] - truth[ok]).T)
    return points[ok], flows[ok], truth[ok], err


def test_motion_field_matches_the_camera_projection() -> None:
    """The ground truth itself: motion_field of back-projected pixels equals projecting the
    same world points through CameraModel.project at both instants."""
    world = approach_world()
    cam0, cam1 = camera(), camera(0.05)
    cols, rows = flow_grid(SENSOR.shape, 16)
    gx, gy = np.meshgrid(cols, rows)
    points = np.stack([gx.ravel(), gy.ravel()], 1).astype(np.float64)
    z = depth_map(cam0, world, 0.4, points)
    rot, trans = relative_motion(cam0, cam1, world, 0.4, 0.44)
    flows = motion_field(points, z, cam0.intrinsic_matrix(), rot, trans)
    r0, p0 = cam0.world_to_camera(world, 0.4)
    rays = np.column_stack([(points - cam0.principal_point) / [cam0.fx, cam0.fy],
                            np.ones(len(points))])
    world_pts = (rays * z[:, None] - p0) @ r0          # R^T (X_cam - t)
    u, v = cam1.project(world, world_pts, 0.44)
    assert np.allclose(flows, np.column_stack([u, v]) - points, atol=1e-9)


def test_flow_towards_a_wall_with_foe_and_time_to_contact() -> None:
    """Driving at 0.5 m/s straight at a wall 1 m away (flow up to 2.4 px): EPE mean below
    0.06 px and median below 0.04 px; FOE within 1 px of the principal point (the heading);
    TTC within 2 % of distance / speed at the second frame."""
    world = approach_world()
    cam = camera()
    points, flows, truth, err = score(cam, cam, world, 1.0, 1.0 + FRAME_S)
    assert err.mean() < 0.06
    assert np.median(err) < 0.04
    x, y, _ = focus_of_expansion(points, flows)
    assert math.hypot(x - cam.principal_point[0], y - cam.principal_point[1]) < 1.0
    tau = time_to_contact(points, flows, (x, y), FRAME_S)
    true_tau = (1.5 - 0.5 * (1.0 + FRAME_S)) / 0.5
    assert tau == pytest.approx(true_tau, rel=0.02)
    # one surface: the disc around the FOE agrees with the whole field
    ahead = time_to_contact_ahead(points, flows, (x, y), FRAME_S, 40.0)
    assert ahead.status == TAU_OK and ahead.vectors > 200
    assert ahead.tau == pytest.approx(true_tau, rel=0.02)
    assert ahead.sigma < 0.02 * true_tau


def test_foe_and_time_to_contact_with_the_camera_yawed_off_the_heading() -> None:
    """Camera yawed 12 deg left of the heading: the FOE is the heading's projection (within
    2 px; it sits 38 px right of centre), the TTC that of the wall point ahead (within 3 %)."""
    world = approach_world()
    cam = camera(math.radians(12.0))
    points, flows, truth, err = score(cam, cam, world, 1.0, 1.0 + FRAME_S)
    assert err.mean() < 0.06
    t1 = 1.0 + FRAME_S
    pose = world.robot_pose(t1)
    u, v = cam.project(world, [[pose.x + 1e4, pose.y, cam.height_m]], t1)
    x, y, _ = focus_of_expansion(points, flows)
    assert math.hypot(x - u[0], y - v[0]) < 2.0
    tau = time_to_contact(points, flows, (x, y), FRAME_S)
    assert tau == pytest.approx((1.5 - pose.x) / 0.5, rel=0.03)
    ahead = time_to_contact_ahead(points, flows, (x, y), FRAME_S, 40.0)
    assert ahead.tau == pytest.approx((1.5 - pose.x) / 0.5, rel=0.03)


def test_flow_of_a_camera_turning_about_its_vertical_axis() -> None:
    """Turning on the spot by 1.5 deg between frames (4.7 px of flow, beyond the window: the
    pyramid): EPE mean below 0.08 px, median below 0.05 px."""
    world = approach_world()
    _, _, truth, err = score(camera(), camera(math.radians(1.5)), world, 1.0, 1.0)
    assert np.median(np.hypot(*truth.T)) > 4.0
    assert err.mean() < 0.08
    assert np.median(err) < 0.05


# -- time to contact of the surface ahead -------------------------------------------------

def wall_and_floor(foe: tuple[float, float], rate: float, junction_px: float, n: int = 1500,
                   seed: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """An expanding field of a far wall (``rate`` per frame) above a floor that meets it
    ``junction_px`` below the FOE: below that the floor's rate grows linearly with the height
    below the FOE (1 / Z of a floor point), as a level camera driving at the wall sees it."""
    rng = np.random.default_rng(seed)
    points = rng.uniform([0, 0], [384, 288], (n, 2))
    d = points - np.asarray(foe)
    k = np.where(d[:, 1] > junction_px, rate * d[:, 1] / junction_px, rate)
    return points, k[:, None] * d


def test_time_to_contact_ahead_ignores_the_nearer_floor() -> None:
    """A wall 2 s ahead (rate 0.02 per frame) above a floor meeting it 25 px below the FOE: the
    whole-field fit is pulled far short by the floor, the disc around the FOE gives the wall's
    tau exactly (the floor inside it rejected), and with 0.01 px of noise within 1 % and its
    standard error within a factor 2 of the scatter over 40 noisy fields."""
    foe = (190.0, 140.0)
    points, flows = wall_and_floor(foe, 0.02, 25.0)
    assert time_to_contact(points, flows, foe, FRAME_S) < 1.0
    exact = time_to_contact_ahead(points, flows, foe, FRAME_S, 60.0)
    assert exact.status == TAU_OK
    assert exact.tau == pytest.approx(2.0, rel=1e-9)
    inside = np.hypot(*(points - foe).T) <= 60.0
    assert 0 < exact.vectors < np.count_nonzero(inside)         # floor vectors dropped
    rng = np.random.default_rng(7)
    taus, sigmas = [], []
    for _ in range(40):
        noisy = flows + 0.01 * rng.standard_normal(flows.shape)
        est = time_to_contact_ahead(points, noisy, foe, FRAME_S, 60.0)
        taus.append(est.tau)
        sigmas.append(est.sigma)
        assert est.rate == pytest.approx(1.0 / est.tau)
    assert np.all(np.abs(np.array(taus) / 2.0 - 1.0) < 0.01)
    assert 0.5 < np.median(sigmas) / np.std(taus) < 2.0


def test_time_to_contact_ahead_over_a_longer_baseline() -> None:
    """k frames of constant approach: points at p in the older frame move to F + (p - F) Z / Z'
    with Z' = Z - k V dt; tau = baseline / rate is that of the newer frame, whatever k."""
    foe = (100.0, 80.0)
    rng = np.random.default_rng(8)
    points = rng.uniform([40, 20], [160, 140], (300, 2))
    z, speed = 3.0, 0.3
    for k in (1, 4, 12):
        z_new = z - k * speed * FRAME_S
        flows = (points - foe) * (z / z_new - 1.0)
        est = time_to_contact_ahead(points, flows, foe, k * FRAME_S, 60.0)
        assert est.tau == pytest.approx(z_new / speed, rel=1e-9)
        # receding, the same baseline: negative
        back = time_to_contact_ahead(points, (points - foe) * (z / (z + k * speed * FRAME_S)
                                                              - 1.0), foe, k * FRAME_S, 60.0)
        assert back.tau == pytest.approx(-(z + k * speed * FRAME_S) / speed, rel=1e-9)


def test_time_to_contact_ahead_reports_why_it_has_none() -> None:
    """NaN with a status: no FOE, too few vectors in the disc (the FOE in a corner of a sparse
    field); no expansion at all is +inf."""
    foe = (150.0, 100.0)
    points, flows = expansion(foe, 0.02)
    assert time_to_contact_ahead(points, flows, foe, FRAME_S, 60.0).status == TAU_OK
    none = time_to_contact_ahead(points, flows, (math.nan, 100.0), FRAME_S, 60.0)
    assert none.status == TAU_NO_FOE and math.isnan(none.tau) and math.isnan(none.sigma)
    few = time_to_contact_ahead(points, flows, (0.0, 0.0), FRAME_S, 20.0, min_vectors=20)
    assert few.status == TAU_FEW_VECTORS and math.isnan(few.tau) and few.vectors < 20
    still = time_to_contact_ahead(points, 0 * flows, foe, FRAME_S, 60.0)
    assert still.status == TAU_OK and still.tau == math.inf
    with pytest.raises(ValueError):
        time_to_contact_ahead(points, flows, foe, 0.0, 60.0)
    with pytest.raises(ValueError):
        time_to_contact_ahead(points, flows, foe, FRAME_S, 0.0)


def test_flow_near_is_the_grid_flow_of_the_disc() -> None:
    """The crop's grid points are the whole image's, and away from its border the crop's flow
    equals the whole image's within 0.01 px."""
    prev, nxt = shifted_texture(128, 1.3, -0.8, noise=0.002)
    vx, vy, valid = lucas_kanade(prev, nxt, 11, stride=4, levels=2)
    points, flows = flow_vectors(vx, vy, valid, 4)
    centre = (61.3, 70.8)
    near_p, near_f = flow_near(prev, nxt, centre, 30.0, 11, stride=4, levels=2)
    inside = np.hypot(*(points - centre).T) <= 30.0
    assert len(near_p) == np.count_nonzero(inside) > 100
    assert np.array_equal(near_p, points[inside])
    assert np.max(np.abs(near_f - flows[inside])) < 0.01
    empty = flow_near(prev, nxt, (500.0, 500.0), 30.0, 11, stride=4)
    assert empty[0].shape == (0, 2) and empty[1].shape == (0, 2)
    assert len(flow_near(prev, nxt, (math.nan, 3.0), 30.0, 11, stride=4)[0]) == 0


# The built-in room through the flow worker's eyes: camera_left of the built-in robot (0.35 m
# above the floor, 0.15 m ahead of and 0.06 m left of the robot's centre, 6 mm lens, 768 x 576
# square sites), driving the first leg of the default loop, (1, 1) to (5, 1.1), at 0.3 m/s
# towards the far wall x = 6, side walls 1.1 and 2.9 m away, the floor in the lower half.
ROOM_SENSOR = SensorGeometry(768, 576, 6.3917, 4.8)
ROOM_CAMERA = CameraModel(sensor=ROOM_SENSOR, lens=Lens(6.0), height_m=0.35,
                          mount=Pose2D(0.15, 0.06, 0.0))
ROOM_SPEED = 0.3


@pytest.fixture(scope="module")
def room():
    world = World(default_world().segments,
                  path=ScriptedPath(DEFAULT_LOOP, speed_m_s=ROOM_SPEED, yaw_rate_rad_s=0.3))
    return world, default_appearance(world)


def room_frame(world: World, look: Appearance, t: float, rng: np.random.Generator
               ) -> np.ndarray:
    """The worker's input at time ``t``: the rendered frame, 50 dB noise, 8 bits, shrunk 2x."""
    g = cv2.cvtColor(ROOM_CAMERA.render(world, look, t), cv2.COLOR_RGB2GRAY)
    g += np.float32(10 ** (-50 / 20)) * rng.standard_normal(g.shape, np.float32)
    return downscale(np.clip(np.rint(g * 255.0), 0, 255).astype(np.uint8), 2)


def room_truth(world: World, t: float) -> float:
    """Time to contact [s] of the wall ahead: the range along the heading over the speed."""
    pose = world.sensor_pose(ROOM_CAMERA.mount, t)
    return float(world.raycast(pose, np.zeros(1), math.inf)[0]) / ROOM_SPEED


@pytest.mark.parametrize(("t", "field_short"), [(1.5, 0.5), (6.0, 0.7), (10.5, 0.97)])
def test_time_to_contact_of_the_wall_ahead_in_the_room(room, t: float, field_short: float
                                                      ) -> None:
    """Driving at the far wall with the side walls and the floor in view (true tau 14.7, 10.2
    and 5.7 s): the whole-field fit is short (39, 60 and 92 % of the truth: the near floor,
    whose share falls as the wall nears); the disc of 60 px around the FOE gives within 2 % of
    the truth over a 12-frame baseline (flow about 2 px at the disc's edge), with a standard
    error below 1.5 %. One frame's flow there is about 0.2 px, and Lucas-Kanade's small-flow
    bias makes a one-frame tau short (79-97 %)."""
    world, look = room
    rng = np.random.default_rng(9)
    k = 12
    older, prev, now = (room_frame(world, look, t - j * FRAME_S, rng) for j in (k, 1, 0))
    truth = room_truth(world, t)
    vx, vy, valid = lucas_kanade(prev, now, 15, stride=8, levels=3)
    points, flows = flow_vectors(vx, vy, valid, 8)
    fx, fy, _ = focus_of_expansion(points, flows)
    assert math.hypot(fx - 191.5, fy - 143.5) < 3.0          # heading = optical axis
    assert time_to_contact(points, flows, (fx, fy), FRAME_S) < field_short * truth
    one = time_to_contact_ahead(points, flows, (fx, fy), FRAME_S, 60.0)
    assert one.status == TAU_OK
    assert 0.7 * truth < one.tau < 1.02 * truth
    near_p, near_f = flow_near(older, now, (fx, fy), 60.0, 15, stride=8, levels=3)
    ahead = time_to_contact_ahead(near_p, near_f, (fx, fy), k * FRAME_S, 60.0,
                                  correlation=15 / 8)
    assert ahead.status == TAU_OK and ahead.vectors > 100
    assert ahead.tau == pytest.approx(truth, rel=0.02)
    assert ahead.sigma < 0.015 * truth
