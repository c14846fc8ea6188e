"""The laser, a sonar and a camera on one robot agree about a person walking through the room.

The robot stands still in the built-in room with the security scenario
(:func:`sims.scenario.security_scenario`) while the first person walks east along y = 3.7 m;
the three sensors look across its path (world +y) from x = 1.5 m, one behind the other. The
scanner and the sonar are read by their drivers over pseudo-terminals, as on the robot; for
each measurement the camera twin renders the scene at the measurement's stamp, and where the
person covers the sensors' axis in that frame, the range the camera sees it at (from the row
its feet meet the floor in, the classic monocular range of a calibrated camera) must be the
range the scanner and the sonar report, and where the camera sees nobody, they must report the
wall behind. Ground truth is the mover's footprint: its near side at y = 3.7 - 0.45 / 2 m.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np
import pytest

from drivers.sick import protocol as p
from drivers.sick.session import SickSession, SickSettings
from drivers.sonar.maxbotix import MODELS
from drivers.sonar.maxbotix_session import SETTINGS as MAXBOTIX_SETTINGS
from drivers.sonar.maxbotix_session import MaxbotixSession
from drivers.transport.serial import SerialPort, SerialSettings
from sims.faults import FaultPlan
from sims.maxbotix_twin import MaxbotixTwin
from sims.pty_line import PtyLine
from sims.scenario import security_scenario
from sims.serial_twin import SimClock
from sims.sick_twin import LMS200, SickTwin
from sims.sonar_physics import Beam
from sims.video.grabber_twin import CameraProducer, CameraSpec
from sims.video.scene import default_appearance
from sims.world import Pose2D, ScriptedPath, World, default_world

ROBOT = (1.5, 1.5)                       # standing still, facing +x: mounts look left (+y)
LIDAR = Pose2D.from_degrees(0.0, 0.10, 90.0)     # world (1.5, 1.6)
SONAR = Pose2D.from_degrees(0.0, 0.0, 90.0)      # world (1.5, 1.5)
CAMERA = CameraSpec(mount=(0.0, -0.10, math.pi / 2), height_m=0.35, snr_db=None, prnu=0.0,
                    defects=0, smear=False)      # world (1.5, 1.4), 0.35 m above the floor
NEAR_SIDE_Y = 3.7 - 0.45 / 2             # the first person's side facing the robot [m]
WALL_Y = 4.0
START_S, END_S = 8.9, 12.3               # world time: before the person reaches x = 1.5 to
                                         # after it has left the camera's view (~11.4 s)
AXIS_MARGIN_PX = 6                       # ~2 cm at the person: a stamp's error cannot matter
TOLERANCE_M = 0.04                       # noise (5 mm + 0.2 %), mm counts, one camera row


def robot_world() -> World:
    room = default_world()
    return World(room.segments, path=ScriptedPath([ROBOT]), reflective=room.reflective,
                 scenario=security_scenario())


class CameraView:
    """The camera twin at an instant, and what the movers changed in its image."""

    def __init__(self, world: World) -> None:
        plain = world.with_scenario(None)   # the same room and lights, nobody in it
        lights = dataclasses.replace(default_appearance(plain), lights=world.scenario.lights)
        self.seen = CameraProducer(CAMERA, world)
        self.empty = CameraProducer(CAMERA, plain, appearance=lights)
        self.camera = self.seen.camera
        self.axis = int(round(self.camera.principal_point[0]))

    def movers(self, t: float) -> np.ndarray:
        """(rows, cols) bool: the sites the movers cover in the frame at ``t`` (both fields
        at ``t``)."""
        return self.seen.sites(t, t) != self.empty.sites(t, t)

    def on_axis(self, mask: np.ndarray) -> bool:
        band = mask[:, self.axis - AXIS_MARGIN_PX:self.axis + AXIS_MARGIN_PX + 1]
        return bool(band.any(axis=0).all())

    def near_axis(self, mask: np.ndarray) -> bool:
        return bool(mask[:, self.axis - AXIS_MARGIN_PX:self.axis + AXIS_MARGIN_PX + 1].any())

    def range_on_axis(self, mask: np.ndarray) -> float:
        """Horizontal range [m] of what the movers put on the optical axis: the lowest row
        they cover there is where its base meets the floor (pitch 0, no distortion: a row
        ``r`` looks down by (r - cy) / fy, so the floor it meets is h fy / (r - cy) away)."""
        rows = np.flatnonzero(mask[:, self.axis])
        cy = self.camera.principal_point[1]
        return CAMERA.height_m * self.camera.fy / (rows.max() + 0.5 - cy)


@pytest.fixture
def robot(tmp_path):
    world, clock = robot_world(), SimClock()
    lidar_twin = SickTwin("lidar", PtyLine(str(tmp_path / "lidar")), LMS200, world, LIDAR,
                          clock, FaultPlan(garbage_on_plug=False))
    lidar_twin.boot_s = 0.0
    model = MODELS["HRLV"]
    sonar_twin = MaxbotixTwin("sonar", PtyLine(str(tmp_path / "sonar")), model, world,
                              Beam(SONAR, math.radians(model.field_of_view_deg),
                                   model.max_range_m), clock,
                              FaultPlan(garbage_on_plug=False))
    lidar = SickSession(SerialPort(lidar_twin.line.link_path, SerialSettings(9600, 8, "N", 1)),
                        SickSettings(boot_timeout_s=3.0, reply_timeout_s=0.5,
                                     mode_timeout_s=1.0, config_timeout_s=2.0), "lidar")
    sonar = MaxbotixSession(SerialPort(sonar_twin.line.link_path, MAXBOTIX_SETTINGS), model,
                            "sonar", lambda: 20.0)
    twins = (lidar_twin, sonar_twin)
    for twin in twins:
        twin.start()
    yield world, clock, lidar, sonar, lidar_twin, sonar_twin
    for session in (lidar, sonar):
        session.close()
    for twin in twins:
        twin.close()


def _read_until(session, clock: SimClock, end_s: float, out: list, failed: list) -> None:
    """Poll ``session`` into ``out`` until a measurement stamped after world time ``end_s``."""
    try:
        while True:
            for measurement in session.poll():
                out.append(measurement.value)
                if clock.world_time(measurement.value.stamp_mono_ns) > end_s:
                    return
    except Exception as exc:  # noqa: BLE001 - reported by the test
        failed.append(exc)


def measured_ns(m, lidar_twin, sent, sonar_bursts, index):
    """When the twin measured what a reading reports [mono ns]: a scan's value ``index``
    at its instant of the sweep, a sonar reading at its burst (the latest before its stamp,
    which is later by how late the session's thread read the frame). Not the stamp: a
    reading read late on a busy machine would be held against the scene of another instant
    (the person's edge crosses the axis in a few ms)."""
    if index is None:
        return max(burst for burst in sonar_bursts if burst <= m.stamp_mono_ns + 1_000_000)
    i = lidar_twin.sent_index(m.ranges, sent)
    assert i is not None
    angle, resolution = lidar_twin.variant
    return sent[i].first_ray_ns + round(p.ray_times_s(angle, resolution)[index] * 1e9)


def test_laser_sonar_and_camera_see_the_person_at_one_range(robot):
    world, clock, lidar, sonar, lidar_twin, sonar_twin = robot
    lidar.open()
    sonar.open()
    # the scenario's clock: START_S into the scene now that both sensors stream
    clock.start_mono_ns = time.monotonic_ns() - int(START_S * 1e9)
    scans: list = []
    readings: list = []
    failed: list = []
    readers = [threading.Thread(target=_read_until, args=(s, clock, END_S, out, failed),
                                daemon=True) for s, out in ((lidar, scans), (sonar, readings))]
    for reader in readers:
        reader.start()
    for reader in readers:
        reader.join(timeout=20.0)
    assert not failed and not any(r.is_alive() for r in readers), failed
    view = CameraView(world)
    sent, bursts = list(lidar_twin.sent_scans), [b for b, _ in sonar_twin.bursts]
    counts = {"lidar on": 0, "lidar off": 0, "sonar on": 0, "sonar off": 0}
    for kind, measurements, y, index in (("lidar", scans, 1.6, 180), ("sonar", readings, 1.5,
                                                                        None)):
        for m in measurements:
            if clock.world_time(m.stamp_mono_ns) < START_S - 0.5:
                continue                        # before the window: maybe no longer listed
            t = clock.world_time(measured_ns(m, lidar_twin, sent, bursts, index))
            if not START_S <= t <= END_S:
                continue
            reported = float(m.ranges[index]) if index is not None else m.range_m
            mask = view.movers(t)
            if view.on_axis(mask):
                camera = 1.4 + view.range_on_axis(mask)     # where the camera puts the side
                assert camera == pytest.approx(NEAR_SIDE_Y, abs=0.03), t
                assert y + reported == pytest.approx(camera, abs=TOLERANCE_M), (kind, t)
                counts[f"{kind} on"] += 1
            elif (kind == "lidar" and not view.near_axis(mask)) or not mask.any():
                # nobody on the scanner's ray; nobody in the camera's view, which holds the
                # sonar's whole cone: the wall behind
                assert y + reported == pytest.approx(WALL_Y, abs=TOLERANCE_M), (kind, t)
                counts[f"{kind} off"] += 1
    # the person covered the axis ~0.3 s, and the scanner's ray was clear before and after
    assert counts["lidar on"] >= 5 and counts["lidar off"] >= 5, counts
    assert counts["sonar on"] >= 2 and counts["sonar off"] >= 2, counts
