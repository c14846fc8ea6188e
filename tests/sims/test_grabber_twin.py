"""The whole camera chain: the twin renders a scene, its decoder samples it (fast or through
the composite signal), the driver session captures it over the device socket. Geometry is
checked against the scene: a painted circle stays a circle, and lands where the published
intrinsics say."""

from __future__ import annotations

import math
import threading

import cv2
import numpy as np
import pytest

from drivers.video.session import FramegrabberSession, GrabberSettings, VideoFrame
from drivers.video.simv4l2 import SCHEME, SimV4l2Source
from sims.serial_twin import SimClock
from sims.video.grabber_twin import CameraSpec, GrabberTwin
from sims.video.scene import Appearance, Disc, Material
from sims.world import World

WALL_X = 2.0
DISC_Y, DISC_Z, DISC_R = 0.4, 0.5, 0.22     # left of and above the optical axis [m]
CAMERA_H = 0.3


def disc_scene() -> tuple[World, Appearance]:
    """A white wall 2 m ahead of a camera at the origin, a black disc on it."""
    world = World([[WALL_X, 2.0, WALL_X, -2.0]])
    white = Material((0.8, 0.8, 0.8), contrast=0.0)
    disc = Disc(0, 2.0 - DISC_Y, DISC_Z, DISC_R, (0.03, 0.03, 0.03))
    return world, Appearance(materials=(white,), markings=(disc,), floor=white, ceiling=white)


def capture(tmp_path, spec: CameraSpec, frames: int = 1, **settings) -> list[VideoFrame]:
    world, look = disc_scene()
    path = str(tmp_path / f"grabber-{spec.sampling}-{spec.path}")
    twin = GrabberTwin("cam", path, spec, world, SimClock(), seed=3, appearance=look)
    twin.start()
    session = FramegrabberSession(lambda: SimV4l2Source(SCHEME + path),
                                  GrabberSettings(exposure_s=spec.exposure_s, **settings),
                                  "cam", threading.Event())
    got: list[VideoFrame] = []
    try:
        session.open()
        for _ in range(200):
            got.extend(m.value for m in session.poll())
            if len(got) >= frames:
                break
    finally:
        session.close()
        twin.close()
    assert len(got) >= frames
    return got


def clean(**kw) -> CameraSpec:
    return CameraSpec(snr_db=None, prnu=0.0, defects=0, smear=False, height_m=CAMERA_H, **kw)


def disc_moments(image: np.ndarray) -> tuple[float, float, float]:
    """Centroid (u, v) [px] and width/height ratio of the dark disc, from intensity-weighted
    second moments (sub-pixel; edges count by how dark they are)."""
    img = image.astype(np.float64)
    white = np.percentile(img, 90)
    black = np.percentile(img, 0.5)
    weight = np.clip((white - img) / (white - black), 0.0, 1.0)
    weight[weight < 0.02] = 0.0
    # only the disc: the largest dark blob and a margin (not the blanking at the line ends)
    count, labels, stats, _ = cv2.connectedComponentsWithStats((weight > 0.5).astype(np.uint8))
    blob = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = stats[blob, :4]
    box = np.zeros_like(weight, dtype=bool)
    box[max(0, y - 4):y + h + 4, max(0, x - 4):x + w + 4] = True
    weight[~box] = 0.0
    v, u = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    total = weight.sum()
    cu, cv = (weight * u).sum() / total, (weight * v).sum() / total
    mu20 = (weight * (u - cu) ** 2).sum() / total
    mu02 = (weight * (v - cv) ** 2).sum() / total
    return cu, cv, math.sqrt(mu20 / mu02)


def expected_centre(frame: VideoFrame) -> tuple[float, float]:
    k = frame.intrinsics
    x, y, z = -DISC_Y, -(DISC_Z - CAMERA_H), WALL_X     # camera frame: x right, y down
    return k.cx + k.fx * x / z, k.cy + k.fy * y / z


@pytest.mark.parametrize(("sampling", "square_pixels", "width"), [
    ("square", "none", 768),      # square-pixel capture
    ("bt601", "crop702", 720),    # BT.601 with the crop-and-resample
    ("bt601", "stretch", 720),
])
def test_a_circle_stays_a_circle(tmp_path, sampling, square_pixels, width):
    (frame,) = capture(tmp_path, clean(sampling=sampling), width=width,
                       square_pixels=square_pixels)
    assert frame.image.shape == (576, 768)
    cu, cv, aspect = disc_moments(frame.image)
    assert aspect == pytest.approx(1.0, abs=0.01)
    eu, ev = expected_centre(frame)
    assert (cu, cv) == pytest.approx((eu, ev), abs=1.0)


def test_bt601_samples_without_resampling_squash_the_circle_by_the_pixel_aspect(tmp_path):
    (frame,) = capture(tmp_path, clean(sampling="bt601"), square_pixels="none")
    assert frame.image.shape == (576, 720)
    cu, cv, aspect = disc_moments(frame.image)
    assert aspect == pytest.approx(54 / 59, rel=0.01)       # the wide samples
    assert frame.intrinsics.fx / frame.intrinsics.fy == pytest.approx(54 / 59)
    eu, ev = expected_centre(frame)                          # and fx != fy still projects
    assert (cu, cv) == pytest.approx((eu, ev), abs=1.0)


def test_analog_path_keeps_the_circle_and_agrees_with_the_fast_path(tmp_path):
    (analog,) = capture(tmp_path, clean(sampling="bt601", path="analog"),
                        square_pixels="crop702")
    (fast,) = capture(tmp_path, clean(sampling="bt601", path="fast"), square_pixels="crop702")
    cu, cv, aspect = disc_moments(analog.image)
    assert aspect == pytest.approx(1.0, abs=0.01)
    fu, fv, _ = disc_moments(fast.image)
    assert (cu, cv) == pytest.approx((fu, fv), abs=0.5)
    diff = np.abs(analog.image.astype(int) - fast.image.astype(int))
    assert np.median(diff) <= 2      # flat areas agree; edges differ by the camera's low-pass


def test_moving_robot_combs_a_woven_frame_but_not_its_fields(tmp_path):
    from sims.world import ScriptedPath

    world, look = disc_scene()
    moving = World(world.segments, path=ScriptedPath([(0.0, 0.0), (0.0, 1.0)], speed_m_s=1.0))
    path = str(tmp_path / "moving")
    # the robot drives +y; the camera looks to its right (+x), at the wall: it pans sideways
    twin = GrabberTwin("cam", path, clean(mount=(0.0, 0.0, -math.pi / 2)), moving, SimClock(),
                       appearance=look)
    twin.start()
    session = FramegrabberSession(lambda: SimV4l2Source(SCHEME + path),
                                  GrabberSettings(square_pixels="none"), "cam",
                                  threading.Event())
    try:
        session.open()
        frames: list[VideoFrame] = []
        while len(frames) < 1:
            frames.extend(m.value for m in session.poll())
    finally:
        session.close()
        twin.close()
    image = frames[0].image.astype(np.float64)
    top, bottom = image[0::2], image[1::2]
    # 20 ms at 1 m/s sideways: the fields are shifted against each other (combing), while
    # within one field, neighbouring lines (one instant) agree
    comb = np.abs(top[:-1] - bottom[:-1]).mean()
    within = np.abs(top[1:] - top[:-1]).mean()
    assert comb > 2 * within
    # and each field is one instant: shifting the bottom field back by the pan realigns it
    shift = round(720 * 0.02 / WALL_X * 1.0)   # fx ~ 720 px, 2 cm at 2 m
    realigned = np.abs(top[:-1, 40:-40] - np.roll(bottom[:-1], -shift, axis=1)[:, 40:-40])
    assert realigned.mean() < 0.5 * comb


def test_faults_silence_and_noise(tmp_path):
    world, look = disc_scene()
    path = str(tmp_path / "faulty")
    twin = GrabberTwin("cam", path, clean(), world, SimClock(), appearance=look)
    twin.start()
    session = FramegrabberSession(lambda: SimV4l2Source(SCHEME + path),
                                  GrabberSettings(square_pixels="none", frame_timeout_s=0.05),
                                  "cam", threading.Event())
    try:
        session.open()
        quiet = _next(session)
        twin.fault("noisy", {"snr_db": 20.0})
        noisy = _next(session, skip=2)
        flat = (slice(20, 80), slice(20, 80))          # plain white wall, top left
        assert noisy.image[flat].std() > 4 * max(quiet.image[flat].std(), 0.5)
        twin.silence(0.3)
        from drivers.errors import DeviceTimeout
        with pytest.raises(DeviceTimeout):
            for _ in range(100):
                session.poll()
    finally:
        session.close()
        twin.close()


def _next(session: FramegrabberSession, skip: int = 0) -> VideoFrame:
    frames: list[VideoFrame] = []
    while len(frames) <= skip:
        frames.extend(m.value for m in session.poll())
    return frames[-1]
