"""Intruder detector (chapter 8.7) on a rendered security-camera sequence with scripted
intruders, mice and light changes: detection and false-alarm rates per frame.

The scene (:func:`security_sequence`, also used by ``bench/vision.py``): a 5 m x 4 m room seen
by a fixed camera in a corner, 2.2 m up, looking down into the room. The room is rendered by
:class:`sims.video.camera.CameraModel` under a scripted ``Appearance.lights(t)``; people and
mice are boxes standing on the floor, projected with ``CameraModel.project`` and composited
over the room (anti-aliased: 4 x 4 supersampled coverage), lit by the same lights; then the
sensor's noise (48 dB) and 8-bit quantisation. A person is a 0.5 x 0.3 m box 1.8 m tall (dark
trousers, a red shirt), a mouse a 0.1 m cube. Ground truth per frame: the person's visible
area and bounding box in pixels (from the coverage) and the light level.

Script (10 frames/s, 300 frames): mice run about from frame 10 on; lights off (30 %) at 30,
back on at 60, a short dip to 50 % at 75-79; from frame 90 a slow drift down to 60 % at 200
and back up to 85 % at 300; a person walks in from the left at 120, stands in the room, the
lights dip to 50 % while he stands (160-169), and he walks out to the right by 215; the
lights go off again at 240 and a second person walks in, in the dark, at 250-299.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from processing.intruder import (
    Detection,
    IntruderDetector,
    change_mask,
    expected_area_px,
    global_gain,
    regions,
    robust_sigma,
    to_grey,
)
from sims.video.camera import CameraModel, Lens, SensorGeometry, SensorTraits, apply_traits
from sims.video.scene import Appearance
from sims.world import Pose2D, World

FPS = 10.0
N_FRAMES = 300
ROOM = (5.0, 4.0)
CAMERA_POSE = Pose2D(0.15, 0.15, math.radians(38.0))
CAMERA_HEIGHT = 2.2
CAMERA_PITCH = -0.50


def lights(t: float) -> float:
    """The scripted illumination gain at ``t`` [s]."""
    n = t * FPS
    if 30 <= n < 60 or n >= 240:
        return 0.3
    if 75 <= n < 80 or 160 <= n < 170:
        return 0.5
    if n < 90:
        return 1.0
    if n < 200:
        return 1.0 - 0.4 * (n - 90) / 110
    return 0.6 + 0.25 * (n - 200) / 100


@dataclass(frozen=True)
class Box:
    """An upright box standing on the floor: centre (x, y) [m], yaw [rad], length (along the
    yaw) x width x height [m], from ``z0`` up, colour (linear RGB)."""

    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float
    rgb: tuple[float, float, float]
    z0: float = 0.0

    def corners(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = []
        for z in (self.z0, self.z0 + self.height):
            for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                dx, dy = a * self.length / 2, b * self.width / 2
                out.append((self.x + c * dx - s * dy, self.y + s * dx + c * dy, z))
        return np.array(out)


# Faces of Box.corners() (outward order does not matter for fillConvexPoly) and their shading.
_FACES = [((4, 5, 6, 7), 1.0), ((0, 1, 5, 4), 0.85), ((1, 2, 6, 5), 0.7),
          ((2, 3, 7, 6), 0.85), ((3, 0, 4, 7), 0.7), ((0, 1, 2, 3), 0.5)]


def person(x: float, y: float, yaw: float) -> list[Box]:
    return [Box(x, y, yaw, 0.3, 0.5, 0.9, (0.08, 0.09, 0.16)),
            Box(x, y, yaw, 0.3, 0.5, 0.9, (0.55, 0.14, 0.10), z0=0.9)]


def mouse(x: float, y: float, yaw: float) -> list[Box]:
    return [Box(x, y, yaw, 0.1, 0.1, 0.1, (0.12, 0.10, 0.09))]


def draw_boxes(cam: CameraModel, world: World, boxes: list[Box], shape: tuple[int, int],
               ss: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance (rows, cols, 3) and coverage (rows, cols) of ``boxes`` seen by ``cam``
    (front faces only, the nearest box drawn last), supersampled ``ss`` x ``ss``."""
    rows, cols = shape
    colour = np.zeros((rows, cols, 3), np.float32)
    alpha = np.zeros((rows, cols), np.float32)
    eye = np.array([*cam.mount.transform_point(0.0, 0.0), cam.height_m])
    order = sorted(boxes, key=lambda b: -math.hypot(b.x - eye[0], b.y - eye[1]))
    for box in order:
        pts = box.corners()
        u, v = cam.project(world, pts, 0.0)
        if not np.all(np.isfinite(u)):
            continue
        x0, x1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, cols)
        y0, y1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, rows)
        if x0 >= x1 or y0 >= y1:
            continue
        fine_c = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss, 3), np.float32)
        fine_a = np.zeros(fine_c.shape[:2], np.float32)
        centre = pts.mean(axis=0)
        for face, shade in _FACES:
            fc = pts[list(face)].mean(axis=0)
            normal = fc - centre
            if np.dot(normal, eye - fc) <= 0:          # faces away from the camera
                continue
            fu = ((u[list(face)] - x0 + 0.5) * ss - 0.5) * 16
            fv = ((v[list(face)] - y0 + 0.5) * ss - 0.5) * 16
            poly = np.rint(np.stack([fu, fv], axis=1)).astype(np.int32)
            cv2.fillConvexPoly(fine_c, poly, [shade * c for c in box.rgb], shift=4)
            cv2.fillConvexPoly(fine_a, poly, 1.0, shift=4)
        a = cv2.resize(fine_a, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        c = cv2.resize(fine_c, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        region_c, region_a = colour[y0:y1, x0:x1], alpha[y0:y1, x0:x1]
        region_c *= 1.0 - a[..., None]
        region_c += c            # c is already coverage-weighted (black outside the faces)
        region_a *= 1.0 - a
        region_a += a
    return colour, alpha


def walk(n: float, n0: float, n1: float, a: tuple[float, float], b: tuple[float, float]
         ) -> tuple[float, float]:
    f = min(max((n - n0) / (n1 - n0), 0.0), 1.0)
    return a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])


def scripted_objects(n: int) -> tuple[list[Box], list[Box]]:
    """(people, mice) at frame ``n``."""
    people: list[Box] = []
    if 120 <= n < 215:
        if n < 150:
            x, y = walk(n, 120, 150, (0.6, 3.6), (2.4, 2.2))
        elif n < 185:
            x, y = 2.4, 2.2
        else:
            x, y = walk(n, 185, 215, (2.4, 2.2), (4.7, 0.4))
        people += person(x, y, 0.6)
    if n >= 250:
        x, y = walk(n, 250, 280, (0.6, 3.6), (3.0, 2.6))
        people += person(x, y, -0.3)
    mice: list[Box] = []
    if n >= 10:
        t = n / FPS
        a = 0.5 * t / 0.6                               # 0.5 m/s round a 0.6 m circle
        mice += mouse(3.0 + 0.6 * math.cos(a), 2.0 + 0.6 * math.sin(a), a + math.pi / 2)
        s = (t * 0.4) % 4.0                             # 0.4 m/s along the far wall, and back
        mice += mouse(1.0 + (s if s < 2.0 else 4.0 - s) * 1.5, 3.8, 0.0)
    return people, mice


@dataclass(frozen=True)
class Frame:
    index: int
    t: float
    image: np.ndarray          # uint8 (rows, cols, 3)
    lights: float
    person_area_px: float      # visible area of people (coverage sum)
    person_bbox: tuple[int, int, int, int] | None


def security_camera(cols: int = 192, rows: int = 144) -> CameraModel:
    """The fixed camera: square pixels on a 6.39 x 4.8 mm sensor, 3 mm lens, 48 dB."""
    return CameraModel(SensorGeometry(cols, rows, 4.8 * cols / rows, 4.8), Lens(3.0),
                       mount=CAMERA_POSE, height_m=CAMERA_HEIGHT, pitch_rad=CAMERA_PITCH,
                       sensor_traits=SensorTraits(snr_db=48.0, seed=3))


def security_sequence(cols: int = 192, rows: int = 144, n_frames: int = N_FRAMES,
                      seed: int = 0) -> Iterator[Frame]:
    """The scripted sequence (module docstring), frame by frame."""
    world = World.from_polygons([[(0.0, 0.0), (ROOM[0], 0.0), ROOM, (0.0, ROOM[1])]])
    look = Appearance(lights=lights, texel_m=0.01)
    cam = security_camera(cols, rows)
    rng = np.random.default_rng(seed)
    for n in range(n_frames):
        t = n / FPS
        gain = lights(t)
        room = cam.render(world, look, t)
        people, mice = scripted_objects(n)
        colour, cover = draw_boxes(cam, world, people + mice, (rows, cols))
        person_cover = draw_boxes(cam, world, people, (rows, cols))[1] if people else None
        image = room * (1.0 - cover[..., None]) + gain * colour
        image = apply_traits(image, cam.sensor_traits, rng)
        image8 = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
        area, bbox = 0.0, None
        if person_cover is not None and person_cover.max() > 0.5:
            area = float(person_cover.sum())
            ys, xs = np.nonzero(person_cover > 0.5)
            bbox = (int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1)
        yield Frame(n, t, image8, gain, area, bbox)


# Person at the far end of the room (~5 m) at 192 x 144 (fx = 40 px/mm * 3 mm = 120 px):
# 0.5 x 1.8 m -> ~520 px^2; a mouse at 2 m: ~40 px^2. The threshold sits in between.
MIN_AREA_192 = 200.0


@dataclass(frozen=True)
class Scores:
    detection_rate: float      # alarms / frames with a person of at least the threshold area
    false_alarm_rate: float    # alarms / frames without any person
    dim_detection_rate: float  # the same as detection_rate, lights at 30 %
    n_positive: int
    n_negative: int
    detections: list[Detection]


def score(frames: list[Frame], detector: IntruderDetector) -> Scores:
    """Run ``detector`` over ``frames``; frames with a partly visible person smaller than the
    threshold count neither way."""
    dets = [detector.update(f.image) for f in frames]
    pos = [d.alarm for f, d in zip(frames, dets, strict=True)
           if f.person_area_px >= detector.min_area_px and f.lights > 0.3]
    dim = [d.alarm for f, d in zip(frames, dets, strict=True)
           if f.person_area_px >= detector.min_area_px and f.lights <= 0.3]
    neg = [d.alarm for f, d in zip(frames, dets, strict=True) if f.person_area_px == 0.0]
    return Scores(float(np.mean(pos)), float(np.mean(neg)), float(np.mean(dim)) if dim else 1.0,
                  len(pos), len(neg), dets)


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    return list(security_sequence())


def test_the_script_has_what_it_promises(frames):
    areas = np.array([f.person_area_px for f in frames])
    assert areas[:120].max() == 0 and areas[215:250].max() == 0
    assert areas[150:185].min() > 2 * MIN_AREA_192         # standing in the room
    assert areas[280:].min() > 2 * MIN_AREA_192
    # The lights really do change the picture (mean level).
    level = np.array([f.image.mean() for f in frames])
    assert level[40] < 0.4 * level[20] and level[195] < 0.7 * level[20]


def test_detects_people_and_ignores_mice_and_light_switches(frames):
    s = score(frames, IntruderDetector(MIN_AREA_192))
    assert s.n_positive > 80 and s.n_negative > 150
    assert s.detection_rate >= 0.97
    assert s.false_alarm_rate == 0.0
    assert s.dim_detection_rate >= 0.9
    # The gain follows the lights (relative to the first frame's).
    gains = np.array([d.gain for d in s.detections[1:]])
    truth = np.array([f.lights for f in frames[1:]])
    assert np.max(np.abs(gains / truth - 1.0)) < 0.05
    # The region found is the person: its box overlaps the true one.
    ious = []
    for f, d in zip(frames, s.detections, strict=True):
        if f.person_bbox is not None and f.person_area_px >= 2 * MIN_AREA_192 and d.alarm:
            ious.append(iou(d.bbox, f.person_bbox))
    assert np.median(ious) > 0.7


def test_the_chapters_plain_difference_raises_false_alarms(frames):
    s = score(frames, IntruderDetector(MIN_AREA_192, normalise_illumination=False))
    assert s.false_alarm_rate > 0.05
    alarms = [d.alarm for d in s.detections]
    assert alarms[30] and not any(alarms[1:30])       # the moment the lights go off


def test_mice_alone_change_pixels_but_stay_below_the_threshold(frames):
    det = IntruderDetector(MIN_AREA_192)
    dets = [det.update(f.image) for f in frames[:30]]
    assert max(d.area_px for d in dets) > 3            # the mice are seen ...
    assert max(d.area_px for d in dets) < MIN_AREA_192 / 4   # ... and are small
    assert not any(d.alarm for d in dets)


def iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    w = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    h = max(0, min(ay + ah, by + bh) - max(ay, by))
    inter = w * h
    return inter / float(aw * ah + bw * bh - inter)


# -- helpers ------------------------------------------------------------------------------

def test_global_gain_is_robust_to_a_large_change():
    rng = np.random.default_rng(0)
    bg = rng.uniform(0.2, 0.8, (120, 160)).astype(np.float32)
    img = 0.4 * bg
    img[:50, :70] = 0.9                                  # 18 % of the image changed
    assert abs(global_gain(img, bg) - 0.4) < 1e-6
    assert global_gain(np.zeros_like(bg), np.zeros_like(bg)) == 1.0


def test_robust_sigma_of_gaussian_noise_with_outliers():
    rng = np.random.default_rng(1)
    v = rng.normal(0.0, 0.02, 20000)
    v[:2000] = 5.0
    assert abs(robust_sigma(v) / 0.02 - 1.0) < 0.15


def test_change_mask_and_regions():
    bg = np.full((60, 80), 0.5, np.float32)
    img = 0.5 * bg
    img[10:30, 20:35] = 0.9
    img[50, 5] = 0.0                                     # a single noisy pixel
    mask = change_mask(img, bg, 0.5, 0.15, 0.02)
    assert mask.dtype == np.uint8 and mask[20, 25] == 255 and mask[0, 0] == 0
    found, cleaned = regions(mask)
    assert len(found) == 1 and found[0].bbox == (20, 10, 15, 20)
    assert 296 <= found[0].area_px <= 300                # the opening rounds the corners
    # Nothing to tell where both the image and the expected level are saturated.
    assert change_mask(np.ones_like(bg), bg, 2.0, 0.15, 0.02).max() == 0


def test_to_grey_scales_every_dtype():
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 0] = (255, 255, 255)
    assert to_grey(rgb)[0, 0] == pytest.approx(1.0)
    assert to_grey(rgb.astype(np.uint16) * 257)[0, 0] == pytest.approx(1.0)
    assert to_grey(np.full((2, 2), 0.25))[1, 1] == pytest.approx(0.25)
    with pytest.raises(ValueError):
        to_grey(np.zeros((2, 2, 4)))


def test_expected_area_and_first_frame():
    assert expected_area_px(0.5, 1.8, 3.0, 120.0, 120.0) == pytest.approx(1440.0)
    det = IntruderDetector(100)
    first = det.update(np.zeros((10, 10), np.uint8))
    assert not first.alarm and first.gain == 1.0 and det.background is not None
    with pytest.raises(ValueError):
        IntruderDetector(0)


def test_a_change_that_stays_put_is_absorbed_but_a_moving_one_is_not():
    """A chair moved into view alarms, then becomes background after absorb_frames; a
    person walking keeps the alarm on."""
    from processing.intruder import IntruderDetector

    rng = np.random.default_rng(5)
    room = rng.uniform(0.3, 0.7, (120, 160)).astype(np.float32)

    def frame(x0: int | None) -> np.ndarray:
        img = room + rng.normal(0, 0.003, room.shape).astype(np.float32)
        if x0 is not None:
            img[40:100, x0:x0 + 30] = 0.05
        return img

    chair = IntruderDetector(min_area_px=500, absorb_frames=40)
    chair.update(frame(None))
    alarms = [chair.update(frame(60)).alarm for _ in range(60)]
    assert all(alarms[:30]) and not any(alarms[45:])
    walker = IntruderDetector(min_area_px=500, absorb_frames=40)
    walker.update(frame(None))
    moving = [walker.update(frame(10 + (k % 60) * 2)).alarm for k in range(60)]
    assert np.mean(moving[5:]) > 0.9
