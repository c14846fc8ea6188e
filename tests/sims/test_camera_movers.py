"""A camera paints the world's movers and lives under its lights.

The camera twin paints a mover only inside the box of sites its outline can reach (a person
covers a few per cent of a view), in one compiled pass (:func:`sims.video.intruders.paint_box`)
against only the walls that can hide it. Ground truth: the same field rendered, then the
reference painting (:func:`sims.video.intruders.paint_movers`) over every site of the field,
against the whole room. The frames must be equal bit for bit, wherever the mover stands: in
full view, close in front of the lens, cut by the frame's edge, straddling the camera's plane,
beside or behind it, partly behind a box, two and three at once, walking between the fields;
for a robot that drives between the fields, a pitched camera, a colour camera, and the fixed
security camera; with numba's pass and with its numpy fallback.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sims.scenario import Mover, Scenario, security_scenario
from sims.video import mover_kernels
from sims.video.camera import apply_traits
from sims.video.grabber_twin import CameraProducer, CameraSpec, luma
from sims.video.intruders import occluders, paint_movers, room_range, world_rays
from sims.world import ScriptedPath, World, default_world

ROOM = [(-3.0, -3.0), (4.0, -3.0), (4.0, 3.0), (-3.0, 3.0)]
BOX = [(1.0, 0.1), (1.2, 0.1), (1.2, 0.25), (1.0, 0.25)]       # hides part of a person at 2 m
# the robot stands at the origin facing +x (a world without a path); a slightly barrel
# distorted lens, as the built-in stereo pair's
SPEC = CameraSpec(mount=(0.0, 0.0, 0.0), height_m=0.35, distortion=(-0.05, 0.0, 0.0, 0.0, 0.0),
                  snr_db=None, prnu=0.0, defects=0, smear=False)
SECURITY = CameraSpec(mount=(0.2, 0.3, math.radians(30)), height_m=2.2,
                      pitch_rad=-math.radians(25), focal_length_mm=3.5, fixed=True,
                      snr_db=None, prnu=0.0, defects=0, smear=False)


def person(x: float, y: float, to: tuple[float, float] | None = None) -> Mover:
    """A person standing at (x, y) [m] (walking to ``to`` at ~1 m/s) in the first 10 s."""
    end = (x, y) if to is None else to
    return Mover((x, y), end, 0.0, 10.0 if to is None else math.dist((x, y), end),
                 width_m=0.45, depth_m=0.3, height_m=1.75)


def mouse(x: float, y: float) -> Mover:
    return Mover((x, y), (x, y), 0.0, 10.0, 0.05, 0.10, 0.05, person=False)


MOUSE = mouse(1.0, -0.2)


def room(*movers: Mover, box: bool = False, path: ScriptedPath | None = None) -> World:
    """The room with ``movers`` in it for the first 10 s of every 20 s."""
    polygons = [ROOM, BOX] if box else [ROOM]
    return World.from_polygons(polygons, path=path,
                               scenario=Scenario(movers, drift=0.0, period_s=20.0))


def reference_frame(producer: CameraProducer, t_first: float, t_second: float
                    ) -> tuple[np.ndarray, int]:
    """(frame, sites painted) of the producer's frame of the fields at ``t_first`` and
    ``t_second`` [s] as a fresh producer (its noise drawn from its seed) makes it, painted
    the reference way: each field's room rendered as the producer renders it, then every
    site of the field given to :func:`paint_movers` against the whole room."""
    cam, world, scenario = producer.camera, producer.world, producer.scenario
    rows, cols = cam.sensor.shape
    camera_rays = producer._camera_rays()       # each site's (x, y, 1), undistorted
    height = producer.appearance.wall_height_m
    image = np.empty((rows, cols, 3), np.float32)
    painted = 0
    for sel, t in ((slice(0, None, 2), t_first), (slice(1, None, 2), t_second)):
        rot, tvec = cam.world_to_camera(world, t)
        if producer.spec.fixed:   # its world rays computed once, for the whole sensor
            rays = (camera_rays @ rot)[sel]
            image[sel] = producer._static_view()[sel] * np.float32(producer.appearance.lights(t))
        else:
            rays = world_rays(camera_rays[sel], rot)
            image[sel] = cam.render(world, producer.appearance, t, rows=sel)
        centre = -rot.T @ tvec
        reach = room_range(world, rays, centre, height)
        painted += paint_movers(image[sel], rays, centre, reach, scenario.active(t),
                                scenario.period_time(t), scenario.lights(t))
    if not producer.spec.colour:
        image = luma(image)
    return apply_traits(image, producer.traits, np.random.default_rng(producer.traits.seed)), \
        painted


def assert_frames_equal(spec: CameraSpec, world: World, t_first: float, t_second: float,
                        seen: bool = True) -> CameraProducer:
    """A producer's first frame equals :func:`reference_frame`'s; returns the producer."""
    producer = CameraProducer(spec, world, seed=3)
    frame = producer.sites(t_first, t_second)
    truth, painted = reference_frame(producer, t_first, t_second)
    painted_here = sum(producer.painted.values())
    assert painted_here == painted
    assert (painted > 0) == seen
    assert frame.dtype == truth.dtype == np.float32
    differ = int(np.count_nonzero(frame != truth))
    assert differ == 0, f"{differ} values differ"
    return producer


@pytest.fixture(params=["compiled", "numpy"])
def painter(request, monkeypatch):
    """Each test twice: with numba's pass and with the numpy fallback."""
    if request.param == "numpy":
        monkeypatch.setattr(mover_kernels, "kernel", lambda: None)
    elif mover_kernels.kernel() is None:
        pytest.skip("numba cannot compile here")
    return request.param


@pytest.mark.parametrize(("x", "y", "seen"), [
    (2.0, 0.0, True),      # ahead, in full view
    (0.65, 0.0, True),     # its front 0.5 m in front of the lens: most of the view
    (0.5, 0.0, True),      # 0.35 m: the whole view
    (2.0, 1.1, True),      # cut by the side of the frame
    (0.6, -0.3, True),     # near, cut by the bottom and a side of the view
    (0.0, 0.3, True),      # straddling the camera's plane, its front edge in view
    (0.0, 1.0, False),     # beside the camera, level with it
    (-1.0, 0.0, False),    # behind
])
def test_a_robot_camera_paints_a_mover_as_the_reference_wherever_it_stands(painter, x, y,
                                                                          seen):
    producer = assert_frames_equal(SPEC, room(person(x, y)), 5.0, 5.0, seen)  # one instant
    producer.sites(15.0, 15.0)                              # gone
    assert producer.painted == {"persons": 0, "small": 0}


@pytest.mark.parametrize("case", ["two at once", "three overlapping", "partly behind a box",
                                  "walking", "robot driving", "pitched", "colour"])
def test_a_robot_camera_paints_as_the_reference_in_every_situation(painter, case):
    spec, box, path, t = SPEC, False, None, (5.0, 5.0)
    movers: tuple[Mover, ...] = (person(2.0, 0.2),)
    if case == "two at once":
        movers = (person(2.0, 0.6), MOUSE)
    elif case == "three overlapping":       # painted in order: the later over the earlier
        movers = (person(3.0, -0.1), person(2.0, 0.2), MOUSE)
    elif case == "partly behind a box":
        box = True
    elif case == "walking":                 # 2 cm between the fields
        movers, t = (person(2.0, -1.0, to=(2.0, 1.0)),), (1.0, 1.02)
    elif case == "robot driving":           # 1 cm between the fields, 0.5 m/s
        path = ScriptedPath([(-1.0, 0.0), (0.0, 0.5), (-1.0, 1.0)], 0.5, 0.3)
        t = (0.5, 0.52)
    elif case == "pitched":
        spec = dataclasses.replace(SPEC, pitch_rad=-0.3, height_m=1.2)
        movers = (person(1.2, 0.3), mouse(2.0, -0.3))
    elif case == "colour":
        spec = dataclasses.replace(SPEC, colour=True)
    painted = assert_frames_equal(spec, room(*movers, box=box, path=path), *t).painted
    assert painted["small"] > 0 or all(m.person for m in movers)


@pytest.mark.parametrize("t", [10.0, 19.0, 27.0, 43.0])   # person, mouse, dark, person
def test_the_security_camera_paints_as_the_reference(painter, t):
    world = default_world(scenario=security_scenario())
    assert_frames_equal(SECURITY, world, t, t + 0.02, seen=t != 27.0)


def test_noise_and_defects_do_not_change_what_is_painted():
    spec = dataclasses.replace(SPEC, snr_db=50.0, prnu=0.01, defects=4, smear=True)
    assert_frames_equal(spec, room(person(0.65, 0.0)), 5.0, 5.02)


def test_the_walls_that_can_hide_a_mover():
    centre = np.array([0.0, 0.0, 0.35])
    faces = person(2.0, 0.0).faces(0.0)
    walls = np.array([[1.0, -0.1, 1.0, 0.1],      # between: kept
                      [1.0, 0.5, 1.0, 2.0],       # beside the line of sight: dropped
                      [3.0, -1.0, 3.0, 1.0],      # behind the person: dropped
                      [1.9, -2.0, 1.9, 2.0],      # through the person: kept
                      [-0.5, -1.0, -0.5, 1.0]])   # behind the camera: dropped
    kept = occluders(walls, centre, faces)
    assert [list(w) for w in kept] == [list(walls[0]), list(walls[3])]
    assert len(occluders(np.zeros((0, 4)), centre, faces)) == 0


def test_every_camera_lives_under_the_scenarios_lights():
    lit = CameraProducer(SPEC, default_world(scenario=security_scenario()))
    plain = CameraProducer(SPEC, default_world())
    t = 27.0                                 # nobody in the room, the lights at 30 %
    ratio = lit.sites(t, t).mean() / plain.sites(t, t).mean()
    assert ratio == pytest.approx(0.3 * (1 + 0.1 * math.sin(2 * math.pi * t / 60)), rel=1e-3)
