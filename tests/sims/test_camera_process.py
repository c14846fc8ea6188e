"""A camera twin in its own process reports a failed start instead of going quiet."""

import logging
import os

from sims.serial_twin import SimClock
from sims.video.grabber_twin import CameraSpec
from sims.video.process import CameraProcess
from sims.world import default_world


def test_a_camera_that_cannot_start_says_why(tmp_path, caplog):
    taken = tmp_path / "cam.sock"
    os.mkdir(taken)                      # a directory where the camera's socket must go
    camera = CameraProcess("cam", str(taken), CameraSpec(), default_world(), SimClock())
    caplog.set_level(logging.ERROR, logger="sims.video.process")
    camera.start()
    try:
        assert camera.ready.wait(60)
        assert "IsADirectoryError" in camera.error and str(taken) in camera.error
        assert any("cam" in r.getMessage() and "failed" in r.getMessage()
                   for r in caplog.records)
    finally:
        camera.close()


def test_a_camera_that_starts_reports_ready(tmp_path):
    camera = CameraProcess("cam", str(tmp_path / "cam.sock"), CameraSpec(), default_world(),
                           SimClock())
    camera.start()
    try:
        assert camera.ready.wait(60) and not camera.error
    finally:
        camera.close()
    assert not camera.error              # a requested stop is no failure
