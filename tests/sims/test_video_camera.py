"""Tests for sims.video.scene and sims.video.camera: the image a camera twin forms.

Ground truth is geometry computed independently of the renderer: projections of painted marks,
the f * r / d size of a disc over non-square sites, OpenCV's own projection, the curve a
straight edge takes under distortion, and measured noise, defect and smear statistics.
"""

import dataclasses
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

# The project is not installed in the test venv; make the repository root importable.
_ROOT = str(Path(__file__).resolve().parents[2])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from sims.video.camera import (  # noqa: E402
    HOT_LEVEL,
    CameraModel,
    Lens,
    SensorGeometry,
    SensorTraits,
    apply_traits,
)
from sims.video.scene import (  # noqa: E402
    Appearance,
    Disc,
    Material,
    Rectangle,
    default_appearance,
    material_gain,
    wall_texels,
)
from sims.world import Pose2D, ScriptedPath, World, default_world  # noqa: E402

WALL_X = 1.5          # the test wall: the line x = 1.5 m, y from +2 to -2 (s_m = 2 - y)
HALF = 2.0
WHITE = 0.9
FLOOR = 0.1
# The robot starts at the origin facing +x (the wall) and drives towards it at 0.2 m/s.
PATH = ScriptedPath([(0.0, 0.0), (0.6, 0.0)], speed_m_s=0.2)
DISC = Disc(0, s_m=HALF - 0.4, z_m=1.3, radius_m=0.08, rgb=(0.0, 0.0, 0.0))    # y = 0.4
CENTRE_DISC = Disc(0, s_m=HALF, z_m=1.0, radius_m=0.1, rgb=(0.0, 0.0, 0.0))    # y = 0


def wall_world(x: float = WALL_X) -> World:
    return World([[x, HALF, x, -HALF]], path=PATH)


def plain(*markings: Disc | Rectangle, texel_m: float = 0.0025) -> Appearance:
    return Appearance(
        materials=(Material((WHITE,) * 3, contrast=0.0),),
        floor=Material((FLOOR,) * 3, contrast=0.0),
        ceiling=Material((0.5,) * 3, contrast=0.0),
        markings=markings,
        texel_m=texel_m,
    )


WORLD = wall_world()
SCENE = plain(DISC, CENTRE_DISC)
EDGE_WORLD = wall_world(1.0)
EDGE_SCENE = plain()


def blackness(image: np.ndarray) -> np.ndarray:
    """1 on the black paint, 0 on the white wall (linear in between)."""
    return np.clip(1.0 - image.mean(axis=2) / WHITE, 0.0, 1.0)


def polygon_centroid(cols: np.ndarray, rows: np.ndarray) -> tuple[float, float]:
    """Area centroid of the closed polygon through (cols, rows) (shoelace)."""
    cross = cols * np.roll(rows, -1) - np.roll(cols, -1) * rows
    area6 = 3.0 * cross.sum()
    return (float(((cols + np.roll(cols, -1)) * cross).sum() / area6),
            float(((rows + np.roll(rows, -1)) * cross).sum() / area6))


def centroid(weight: np.ndarray, col: float, row: float, half: int = 60
             ) -> tuple[float, float, float, float]:
    """(col, row, var_col, var_row) of ``weight`` in a window around (col, row)."""
    r0, c0 = int(round(row)) - half, int(round(col)) - half
    w = weight[r0:r0 + 2 * half + 1, c0:c0 + 2 * half + 1]
    rr, cc = np.mgrid[r0:r0 + w.shape[0], c0:c0 + w.shape[1]]
    total = w.sum()
    mc, mr = (w * cc).sum() / total, (w * rr).sum() / total
    vc = (w * (cc - mc) ** 2).sum() / total
    vr = (w * (rr - mr) ** 2).sum() / total
    return float(mc), float(mr), float(vc), float(vr)


# -- projection -----------------------------------------------------------------------------

def test_intrinsics_follow_the_non_square_sites() -> None:
    cam = CameraModel()
    assert cam.sensor.site_w_mm == pytest.approx(6.4 / 604)
    assert cam.sensor.site_h_mm == pytest.approx(4.8 / 576)
    assert cam.fx == pytest.approx(6.0 / (6.4 / 604))
    assert cam.fy == pytest.approx(6.0 / (4.8 / 576))
    assert cam.principal_point == (301.5, 287.5)
    assert cam.lens.distortion.tolist() == [0.0] * 5
    lens = Lens(k1=0.1, k2=0.2, p1=0.3, p2=0.4, k3=0.5)
    assert lens.distortion.tolist() == [0.1, 0.2, 0.3, 0.4, 0.5]   # plumb_bob order


def test_project_puts_the_axis_on_the_sensor_centre_and_scales_by_site_pitch() -> None:
    cam = CameraModel(height_m=1.0)
    cols, rows = cam.project(WORLD, [[2.0, 0.0, 1.0], [2.0, -0.1, 1.2], [-1.0, 0.0, 1.0]], 0.0)
    assert (cols[0], rows[0]) == pytest.approx((301.5, 287.5))
    # 0.1 m to the right and 0.2 m up, at 2 m: f X / Z over each pitch.
    assert cols[1] == pytest.approx(301.5 + 6.0 * 0.1 / 2.0 / (6.4 / 604))
    assert rows[1] == pytest.approx(287.5 - 6.0 * 0.2 / 2.0 / (4.8 / 576))
    assert math.isnan(cols[2]) and math.isnan(rows[2])          # behind the camera


def test_project_agrees_with_opencv() -> None:
    world = default_world()
    cam = CameraModel(lens=Lens(6.0, k1=-0.21, k2=0.08, p1=0.002, p2=-0.003, k3=-0.01),
                      mount=Pose2D(0.12, -0.05, 0.3), height_m=0.45, pitch_rad=0.12)
    t = 7.3
    rot, tvec = cam.world_to_camera(world, t)
    rng = np.random.default_rng(3)
    cam_pts = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-0.8, 0.8, 200),
                               rng.uniform(1.0, 5.0, 200)])
    pts = (cam_pts - tvec) @ rot                                   # back to the world frame
    cols, rows = cam.project(world, pts, t)
    rvec, _ = cv2.Rodrigues(rot)
    ref, _ = cv2.projectPoints(pts, rvec, tvec, cam.intrinsic_matrix(), cam.lens.distortion)
    np.testing.assert_allclose(np.column_stack([cols, rows]), ref.reshape(-1, 2), atol=1e-6)
    # The camera centre is where the mount puts it on the robot, at its height.
    pose = world.sensor_pose(cam.mount, t)
    np.testing.assert_allclose(-rot.T @ tvec, [pose.x, pose.y, 0.45], atol=1e-12)


# -- rendering ------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("lens", "pitch", "mount_yaw", "t"),
    [
        (Lens(), 0.0, 0.0, 0.0),
        (Lens(k1=-0.25, k2=0.05), 0.0, 0.0, 0.0),
        (Lens(k1=-0.12, p1=0.004, p2=-0.002), 0.1, 0.06, 1.0),      # robot moved 0.2 m
    ],
)
def test_painted_disc_images_where_its_centre_projects(
        lens: Lens, pitch: float, mount_yaw: float, t: float) -> None:
    cam = CameraModel(lens=lens, mount=Pose2D(0.0, 0.0, mount_yaw), height_m=1.0,
                      pitch_rad=pitch)
    cols, rows = cam.project(WORLD, [[WALL_X, HALF - DISC.s_m, DISC.z_m]], t)
    image = cam.render(WORLD, SCENE, t)
    mc, mr, _, _ = centroid(blackness(image), cols[0], rows[0])
    assert abs(mc - cols[0]) < 0.5 and abs(mr - rows[0]) < 0.5
    # Tighter: the centroid of the disc's exact image (its rim projected point by point; with
    # distortion it is not the image of the centre).
    angle = np.linspace(0.0, 2.0 * math.pi, 4000, endpoint=False)
    rim = np.column_stack([np.full_like(angle, WALL_X),
                           HALF - DISC.s_m + DISC.radius_m * np.cos(angle),
                           DISC.z_m + DISC.radius_m * np.sin(angle)])
    pc, pr = polygon_centroid(*cam.project(WORLD, rim, t))
    assert abs(mc - pc) < 0.05 and abs(mr - pr) < 0.05
    # Off-centre (y = +0.4 m is to the camera's left, z above it), so a mirrored or flipped
    # image would fail.
    assert cols[0] < 200 and rows[0] < 200


def test_fronto_parallel_disc_size_is_f_r_over_d_in_each_site_pitch() -> None:
    cam = CameraModel(height_m=1.0)
    image = cam.render(WORLD, SCENE, 0.0)
    mc, mr, vc, vr = centroid(blackness(image), 301.5, 287.5, half=70)
    assert (mc, mr) == pytest.approx((301.5, 287.5), abs=0.05)
    # A uniform ellipse with semi-axes a, b has variances a^2 / 4 and b^2 / 4.
    semi_cols, semi_rows = 2.0 * math.sqrt(vc), 2.0 * math.sqrt(vr)
    image_r_mm = 6.0 * CENTRE_DISC.radius_m / WALL_X
    assert semi_cols == pytest.approx(image_r_mm / (6.4 / 604), rel=0.01)     # 37.8 sites
    assert semi_rows == pytest.approx(image_r_mm / (4.8 / 576), rel=0.01)     # 48.0 rows
    assert semi_rows / semi_cols == pytest.approx((6.4 / 604) / (4.8 / 576), rel=0.003)


def floor_edge_rows(image: np.ndarray, first_row: int = 330) -> np.ndarray:
    """Per column, the sub-site row of the wall-to-floor edge (wall bright above it)."""
    grey = image[first_row:].mean(axis=2)
    wall, floor = grey[0, 302], grey[-1, 302]            # as stored in the texture atlas
    assert wall == pytest.approx(WHITE, abs=1e-3) and floor == pytest.approx(FLOOR, abs=1e-3)
    level = (grey - floor) / (wall - floor)
    return first_row - 0.5 + np.clip(level, 0.0, 1.0).sum(axis=0)


def test_straight_wall_edge_is_straight_without_distortion_and_curved_with_k1() -> None:
    straight = CameraModel(height_m=0.3)
    edge = floor_edge_rows(straight.render(EDGE_WORLD, EDGE_SCENE, 0.0))
    # z = 0 at 1 m, 0.3 m below the axis: row cy + fy * 0.3 everywhere.
    np.testing.assert_allclose(edge, 287.5 + 0.3 * straight.fy, atol=0.3)

    barrel = CameraModel(lens=Lens(k1=-0.2), height_m=0.3)
    edge = floor_edge_rows(barrel.render(EDGE_WORLD, EDGE_SCENE, 0.0))
    y = np.linspace(-0.8, 0.8, 4001)
    cols, rows = barrel.project(EDGE_WORLD, np.column_stack([np.full_like(y, 1.0), y, 0 * y]),
                                0.0)
    order = np.argsort(cols)
    expected = np.interp(np.arange(604), cols[order], rows[order])
    # Each site shows what its centre sees (no area integration): the edge lands on the
    # nearest half row.
    np.testing.assert_allclose(edge, expected, atol=0.51)
    assert np.abs(edge - expected).mean() < 0.3
    assert edge[302] - edge[0] > 12.0          # bowed: the middle lower than the ends


def test_fields_are_rendered_at_their_own_instants() -> None:
    cam = CameraModel(height_m=1.0)
    early, late = cam.render(WORLD, SCENE, 0.0), cam.render(WORLD, SCENE, 0.02 * 40)
    top = cam.render(WORLD, SCENE, 0.0, rows=slice(0, None, 2))
    bottom = cam.render(WORLD, SCENE, 0.02 * 40, rows=slice(1, None, 2))
    assert top.shape == bottom.shape == (288, 604, 3)
    np.testing.assert_array_equal(top, early[0::2])
    np.testing.assert_array_equal(bottom, late[1::2])
    # The robot drove 0.16 m towards the wall: the discs grew.
    assert np.abs(late[1::2] - early[1::2]).max() > 0.5
    assert blackness(late).sum() > 1.1 * blackness(early).sum()


def test_rays_over_and_under_the_wall_see_ceiling_and_floor() -> None:
    cam = CameraModel(height_m=1.0)
    far = wall_world(6.0)                       # top of the wall at 1.5 m above the axis / 6 m
    image = cam.render(far, plain(texel_m=0.01), 0.0)
    assert image[0, 302] == pytest.approx([0.5] * 3, abs=1e-3)          # ceiling
    assert image[287, 302] == pytest.approx([WHITE] * 3, abs=1e-3)      # wall
    assert image[575, 302] == pytest.approx([FLOOR] * 3, abs=1e-3)      # floor
    # The wall's top edge sits where z = 2.5 m projects.
    _, rows = cam.project(far, [[6.0, 0.0, 2.5]], 0.0)
    column = image[:, 302].mean(axis=1)
    assert column[int(rows[0]) - 1] == pytest.approx(0.5, abs=1e-3)
    assert column[int(rows[0]) + 2] == pytest.approx(WHITE, abs=1e-3)


def test_lights_scale_the_image() -> None:
    cam = CameraModel(height_m=1.0)
    dim = dataclasses.replace(SCENE, lights=lambda t: 0.5 if t > 1.0 else 1.0)
    np.testing.assert_allclose(cam.render(WORLD, dim, 2.0), 0.5 * cam.render(WORLD, SCENE, 2.0),
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(cam.render(WORLD, dim, 0.0), cam.render(WORLD, SCENE, 0.0))


def test_default_world_shows_the_blue_poster_where_it_projects() -> None:
    world = default_world()
    appearance = default_appearance(world)
    cam = CameraModel()                       # at t = 0 the robot is at (1, 1) facing +x
    image = cam.render(world, appearance, 0.0)
    cols, rows = cam.project(world, [[6.0, 1.0, 0.65]], 0.0)   # blue poster, right wall
    r, g, b = image[int(round(rows[0])), int(round(cols[0]))]
    assert b > 0.5 and b > 4 * r and b > 4 * g
    # Textured walls: real contrast from site to site, not flat colour.
    assert image[:, :, 1].std() > 0.05
    assert np.abs(np.diff(image[100:200, :, 1], axis=1)).mean() > 0.005


# -- scene ----------------------------------------------------------------------------------

def test_textures_are_deterministic_and_have_contrast_at_1_to_10_cm() -> None:
    world = default_world()
    appearance = default_appearance(world)
    a, b = wall_texels(world, appearance, 2), wall_texels(world, appearance, 2)
    np.testing.assert_array_equal(a, b)
    gain = material_gain(Material((1, 1, 1), contrast=0.35, seed=5), 400, 1000, 0.005)
    assert gain.std() == pytest.approx(0.35, rel=0.15)
    for lag_m in (0.01, 0.03, 0.1):
        lag = int(lag_m / 0.005)
        difference = np.abs(gain[:, lag:] - gain[:, :-lag]).mean()
        assert difference > 0.1, lag_m
    other = material_gain(Material((1, 1, 1), contrast=0.35, seed=6), 400, 1000, 0.005)
    assert np.abs(other - gain).mean() > 0.1
    # The default posters are distinct colours, and the disc sits on its white square.
    posters = [m for m in appearance.markings if isinstance(m, Rectangle)]
    assert len({m.rgb for m in posters}) == len(posters) >= 4
    disc = next(m for m in appearance.markings if isinstance(m, Disc))
    square = next(m for m in posters if (m.segment, m.s_m, m.z_m) == (disc.segment, disc.s_m,
                                                                      disc.z_m))
    assert min(square.rgb) > 0.9 and max(disc.rgb) < 0.05
    assert square.width_m > 2 * disc.radius_m


# -- sensor traits --------------------------------------------------------------------------

GREY = np.full((576, 604, 3), 0.5, np.float32)


@pytest.mark.parametrize("snr_db", [40.0, 50.0])
def test_measured_snr_matches_the_configured_one(snr_db: float) -> None:
    out = apply_traits(GREY, SensorTraits(snr_db=snr_db), np.random.default_rng(1))
    measured = 20.0 * math.log10(1.0 / float((out - GREY).std()))
    assert abs(measured - snr_db) < 1.0
    assert float(out.mean()) == pytest.approx(0.5, abs=1e-3)
    np.testing.assert_array_equal(apply_traits(GREY, SensorTraits(), np.random.default_rng(1)),
                                  GREY)


def test_prnu_is_a_fixed_gain_pattern_of_the_given_spread() -> None:
    traits = SensorTraits(prnu=0.04, seed=9)
    one = apply_traits(GREY, traits, np.random.default_rng(1))
    two = apply_traits(GREY, traits, np.random.default_rng(2))
    np.testing.assert_array_equal(one, two)                  # fixed, not noise
    spread = (one.max() - one.min()) / 0.5
    assert spread == pytest.approx(0.04, rel=0.02)
    other = apply_traits(GREY, dataclasses.replace(traits, seed=10), np.random.default_rng(1))
    assert np.abs(other - one).mean() > 0.001


def test_defects_count_and_stay_at_their_sites_in_each_field() -> None:
    traits = SensorTraits(defects=12, seed=4)
    sensor = SensorGeometry()
    frame = apply_traits(GREY, traits, np.random.default_rng(0), sensor=sensor)
    bad = np.argwhere(np.any(frame != 0.5, axis=2))
    assert len(bad) == 12
    assert set(np.unique(frame[bad[:, 0], bad[:, 1]])) <= {0.0, HOT_LEVEL}
    for parity in (0, 1):
        field = apply_traits(GREY[parity::2], traits, np.random.default_rng(0),
                             rows=slice(parity, None, 2), sensor=sensor)
        np.testing.assert_array_equal(field, frame[parity::2])
    moved = apply_traits(GREY, dataclasses.replace(traits, seed=5), np.random.default_rng(0))
    assert not np.array_equal(moved, frame)


def test_smear_brightens_the_column_above_a_saturated_spot() -> None:
    image = np.full((576, 604, 3), 0.2, np.float32)
    image[300:303, 100:103] = 5.0                            # a lamp, 4 over white
    plain_out = apply_traits(image, SensorTraits(), np.random.default_rng(0))
    np.testing.assert_array_equal(plain_out, image)
    out = apply_traits(image, SensorTraits(smear=True, smear_fraction=0.02),
                       np.random.default_rng(0))
    np.testing.assert_allclose(out[:300, 100:103], 0.2 + 0.02 * 3 * 4.0, rtol=1e-5)
    assert np.all(out[303:, 100:103] == 0.2)                 # nothing below the spot
    assert np.all(out[:, :100] == 0.2) and np.all(out[:, 103:] == 0.2)
    assert out[300:303, 100:103].max() <= 1.0 + 0.02 * 2 * 4.0 + 1e-6


def test_a_painted_lamp_smears_a_bright_column_in_the_rendered_image() -> None:
    lamp = Disc(0, s_m=HALF, z_m=0.8, radius_m=0.02, rgb=(8.0, 8.0, 8.0))
    scene = plain(lamp)
    cam = CameraModel(height_m=1.0, sensor_traits=SensorTraits(smear=True))
    ideal = cam.render(WORLD, scene, 0.0)
    assert ideal.max() > 7.0
    out = cam.expose(WORLD, scene, 0.0, np.random.default_rng(0))
    cols, rows = cam.project(WORLD, [[WALL_X, 0.0, lamp.z_m]], 0.0)
    c, r = int(round(cols[0])), int(round(rows[0]))
    above = out[: r - 20, c].mean(axis=1)
    assert np.all(above > WHITE + 0.3)                       # a bright column up to row 0
    np.testing.assert_allclose(out[: r - 20, c - 30], WHITE, atol=1e-3)
    np.testing.assert_allclose(out[r + 20:, c], ideal[r + 20:, c], atol=1e-6)
