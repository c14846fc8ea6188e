"""``percept snapshot``: the pictures' pixels against known geometry, image decoding per
encoding, and the command over an in-process daemon with a SICK and a camera twin."""

from __future__ import annotations

import math
import textwrap

import cv2
import numpy as np
import pytest

from drivers.pose import Pose2D
from percept import cli
from percept import config as config_mod
from percept import snapshot as snap
from percept.robot import robot_daemon
from processing.laser import ScannerMount, scan_to_points
from sims.world import default_world
from tests.conftest import free_port, wait_for


def _red_pixels(image):
    """(rows, cols) of the scan's red dots."""
    b, g, r = (image[..., i].astype(int) for i in range(3))
    return np.nonzero((r > 150) & (g < 80) & (b < 80))


def test_a_wall_two_metres_ahead_is_drawn_at_its_scaled_column():
    # a flat wall at x = 2 m across y = -1..1 m, scanner at the robot's origin looking ahead
    angles = np.radians(np.arange(0.0, 180.5, 0.5))
    phi = angles - math.pi / 2
    with np.errstate(divide="ignore"):
        ranges = np.where(np.abs(2.0 * np.tan(phi)) <= 1.0, 2.0 / np.cos(phi), np.inf)
    points = scan_to_points(ranges, 0.0, math.radians(0.5), ScannerMount())
    picture = snap.render_scan(points, [(2.0, -1.0, 2.0, 1.0)], device="lidar",
                               stamp_ns=1_700_000_000_000_000_000, extent_m=3.0)
    image = picture.image
    assert image.shape == (800 + snap.TITLE_PX, 800, 3)
    # 6 m over the 720 px between the margins: 120 px/m, x = 2 m at 40 + 5 * 120 px
    assert picture.frame.scale == pytest.approx(120.0)
    rows, cols = _red_pixels(image)
    assert len(cols) > 100
    assert abs(cols - 640).max() <= 3                          # every dot on the wall's column
    top, bottom = snap.TITLE_PX + 40 + 2 * 120, snap.TITLE_PX + 40 + 4 * 120   # y = +1, -1 m
    assert rows.min() >= top - 3 and rows.max() <= bottom + 3
    assert rows.min() <= top + 3 and rows.max() >= bottom - 3  # the whole wall, end to end
    # the robot's origin is the plot's centre: (0, 0) m at pixel (400, 44 + 400)
    assert picture.frame.to_px(0.0, 0.0) == pytest.approx((400.0, snap.TITLE_PX + 400.0))


def test_a_simulated_scan_falls_on_the_world_walls():
    world = default_world()
    robot = Pose2D(1.5, 1.2, 0.4)
    mount = Pose2D(0.1, 0.0, 0.0)
    angles = np.radians(np.arange(0.0, 181.0, 1.0))
    sensor = robot.compose(mount)
    # the scanner's ray a points at a - 90 degrees from its forward (the mount's yaw)
    ranges = world.raycast(sensor, angles - math.pi / 2, 8.0)
    points = scan_to_points(ranges, 0.0, math.radians(1.0), ScannerMount(0.1, 0.0, 0.0))
    picture = snap.render_scan(points, device="lidar", stamp_ns=None)
    rows, cols = _red_pixels(picture.image)
    assert len(rows) > 200
    frame = picture.frame
    x = frame.x0 + (cols - frame.col0) / frame.scale             # pixel -> robot frame [m]
    y = frame.y0 + (frame.row0 - rows) / frame.scale
    c, s = math.cos(robot.yaw), math.sin(robot.yaw)
    wx, wy = robot.x + c * x - s * y, robot.y + s * x + c * y    # -> world [m]
    segments = world.segments_at(None)
    a, b = segments[:, :2], segments[:, 2:4]

    def distance(px, py):
        p = np.array([px, py])
        t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a),
                    0, 1)
        return np.hypot(*(a + t[:, None] * (b - a) - p).T).min()

    far = [distance(px, py) for px, py in zip(wx, wy, strict=True)]
    # a dot is 2 px in radius, a pixel 1 / scale m
    assert max(far) < 3.5 / frame.scale


def test_the_grid_picture_matches_a_synthetic_grid():
    width, height, res = 20, 10, 0.1
    cells = np.full((height, width), -1, np.int8)
    cells[0, :] = 100                  # the bottom row (y from the origin) occupied
    cells[:, 0] = 0                    # the left column free
    cells[5, 10] = 50
    picture = snap.render_grid(cells.reshape(-1), width, height, res, (-1.0, -0.5),
                               name="sonar_map", stamp_ns=1_700_000_000_000_000_000)
    image, frame = picture.image, picture.frame
    assert image.shape[1] == 800
    for row in range(height):
        for col in range(width):
            x, y = -1.0 + (col + 0.5) * res, -0.5 + (row + 0.5) * res
            c, r = (int(round(float(v))) for v in frame.to_px(x, y))
            value = int(cells[row, col])
            expected = 128 if value < 0 else 255 - value * 255 // 100
            assert tuple(image[r, c]) == (expected,) * 3, (row, col)
    # a cell is 0.1 m: 72 px at the 2 m the plot spans over 720 px
    assert frame.scale == pytest.approx(360.0)


def _bgr_pattern(h=4, w=6):
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("encoding, code, channels", [
    ("bgr8", None, 3), ("rgb8", cv2.COLOR_BGR2RGB, 3), ("bgra8", cv2.COLOR_BGR2BGRA, 4),
    ("rgba8", cv2.COLOR_BGR2RGBA, 4)])
def test_colour_encodings_decode_to_the_same_pixels(encoding, code, channels):
    bgr = _bgr_pattern()
    pixels = bgr if code is None else cv2.cvtColor(bgr, code)
    step = 6 * channels + 5                                   # rows padded
    data = np.zeros((4, step), np.uint8)
    data[:, :6 * channels] = pixels.reshape(4, -1)
    assert np.array_equal(snap.image_to_bgr(encoding, 6, 4, step, data.tobytes()), bgr)


def test_mono_and_float_encodings():
    grey = np.arange(24, dtype=np.uint8).reshape(4, 6) * 10
    out = snap.image_to_bgr("mono8", 6, 4, 6, grey.tobytes())
    assert np.array_equal(out, np.repeat(grey[:, :, None], 3, axis=2))
    wide = grey.astype("<u2") * 256 + 7
    assert np.array_equal(snap.image_to_bgr("mono16", 6, 4, 12, wide.tobytes())[..., 0], grey)
    depth = np.linspace(1.0, 3.0, 24, dtype="<f4").reshape(4, 6)
    depth[0, 0] = np.nan
    out = snap.image_to_bgr("32FC1", 6, 4, 24, depth.tobytes())[..., 0]
    lo, hi = depth[0, 1], depth[3, 5]                          # the finite min and max
    assert out[2, 0] == pytest.approx(255 * (depth[2, 0] - lo) / (hi - lo), abs=1)
    assert out[3, 5] == 255 and out[0, 1] == 0 and out[0, 0] == 0   # NaN drawn black


@pytest.mark.parametrize("encoding", ["yuv422_yuy2", "yuv422"])
def test_yuv422_orders_decode_to_the_studio_range_grey(encoding):
    luma = np.array([[16, 60, 100, 140, 200, 235]] * 2, np.uint8)
    packed = np.empty((2, 12), np.uint8)
    y_at, c_at = (0, 1) if encoding == "yuv422_yuy2" else (1, 0)   # YUYV or UYVY
    packed[:, y_at::2] = luma
    packed[:, c_at::2] = 128                                  # no colour
    out = snap.image_to_bgr(encoding, 6, 2, 12, packed.tobytes())
    expected = np.clip(np.round((luma.astype(float) - 16) * 255 / 219), 0, 255)
    for channel in range(3):
        assert np.abs(out[..., channel] - expected).max() <= 2


def test_bad_images_are_refused():
    with pytest.raises(snap.SnapshotError, match="unsupported"):
        snap.image_to_bgr("bayer_rggb8", 2, 2, 2, bytes(4))
    with pytest.raises(snap.SnapshotError, match="do not hold"):
        snap.image_to_bgr("mono8", 4, 4, 4, bytes(10))


def test_camera_picture_marks_the_box_and_landmarks():
    bgr = np.full((100, 160, 3), 40, np.uint8)
    picture = snap.render_camera(bgr, device="cam", stamp_ns=1, encoding="mono8",
                                 boxes=[(20, 30, 40, 20, "ALARM")],
                                 landmarks=[("red_poster", 120.0, 70.0)])
    image = picture.image
    assert image.shape == (100 + snap.TITLE_PX, 160, 3)
    top = snap.TITLE_PX
    assert tuple(image[top + 30, 40]) == (0, 0, 255)         # the box's top edge
    assert tuple(image[top + 50, 20]) == (0, 0, 255)         # its left edge
    assert tuple(image[top + 40, 40]) == (40, 40, 40)        # inside untouched
    assert tuple(image[top + 70, 120]) == (0, 200, 0)        # the landmark's cross


def test_path_picture_draws_both_paths():
    t = np.linspace(0, math.pi, 50)
    truth = np.column_stack((np.cos(t), np.sin(t), t))
    odom = truth + [0.3, 0.0, 0.0]
    picture = snap.render_path(odom, truth, name="odometry", stamp_ns=1)
    frame = picture.frame
    for path, colour in ((truth, snap.TRUTH_COLOUR), (odom, snap.ODOM_COLOUR)):
        c, r = (int(round(float(v))) for v in frame.to_px(*path[25, :2]))
        patch = picture.image[r - 1:r + 2, c - 1:c + 2].reshape(-1, 3)
        assert any(tuple(p) == colour for p in patch)


def test_write_png_reports_failure(tmp_path):
    with pytest.raises(snap.SnapshotError):
        snap.write_png(str(tmp_path / "missing" / "x.png"), np.zeros((2, 2, 3), np.uint8))


def test_snapshot_command_over_a_daemon_with_a_scanner_and_a_camera(tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "_install_signals", lambda stop: None)   # pytest keeps SIGINT
    path = tmp_path / "robot.toml"
    path.write_text(textwrap.dedent(f"""
        [bus]
        prefix = "s{free_port()}"
        listen = ["tcp/127.0.0.1:{free_port()}"]
        [sim]
        link_dir = "{tmp_path / 'links'}"
        speed_m_s = 0.0
        [[device]]
        name = "lidar"
        kind = "sick_lms"
        twin = true
        twin_boot_s = 0.1
        mount = [0.1, 0.0, 0.0]
        resolution_deg = 1.0
        [[device]]
        name = "cam"
        kind = "framegrabber"
        twin = true
        mount = [0.1, 0.0, 0.0]
        twin_snr_db = 0.0
    """))
    config = config_mod.load(str(path))
    daemon = robot_daemon(config)
    daemon.start()
    try:
        wait_for(lambda: all(d.state == "STREAMING" for d in daemon.devices.values()), 30,
                 "both devices to stream")
        out = tmp_path / "pictures"
        args = cli.build_parser().parse_args(["snapshot", str(out), "--config", str(path),
                                              "--timeout", "2"])
        assert args.func(args) == 0
    finally:
        daemon.shutdown()
    scan = cv2.imread(str(out / "scan_lidar.png"))
    camera = cv2.imread(str(out / "camera_cam.png"))
    assert scan.shape == (800 + snap.TITLE_PX, 800, 3)
    assert camera.shape == (576 + snap.TITLE_PX, 768, 3)
    assert len(_red_pixels(scan)[0]) > 100                   # the scan's points
    assert camera[snap.TITLE_PX:].std() > 10                  # the room, not a blank frame
    assert (out / "odometry.png").exists()                   # the simulation's ground truth
