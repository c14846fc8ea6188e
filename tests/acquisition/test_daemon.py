"""The daemon in-process: absent devices, the watchdog rule, temperature streams."""

from __future__ import annotations

import math
import socket
import sys
import time

import pytest

from acquisition.config import parse
from acquisition.threads import SWITCH_INTERVAL_S
from bus import messages
from bus.sdnotify import Notifier
from bus.session import StreamPublisher, open_session
from drivers.sonar.maxbotix import MODELS
from percept.robot import robot_daemon
from sims.faults import FaultPlan
from sims.maxbotix_twin import MaxbotixTwin
from sims.pty_line import PtyLine
from sims.sonar_physics import Beam
from sims.world import Pose2D, World
from tests.conftest import free_port, wait_for

WALL = World.from_polygons([[(2.0, -5.0), (2.0, 5.0)]])


def config_for(tmp_path, port_path, **extra):
    data = {
        "bus": {"prefix": f"d{free_port()}", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "device": [{"name": "front", "kind": "maxbotix", "model": "LV", "port": str(port_path),
                    "reconnect_min_s": 0.05, "reconnect_max_s": 0.2, **extra}],
    }
    return parse(data, str(tmp_path / "inline.toml"))


@pytest.fixture
def daemon_factory():
    made = []

    def make(config, notifier=None):
        daemon = robot_daemon(config, notifier)
        made.append(daemon)
        daemon.start()
        return daemon

    yield make
    for daemon in made:
        daemon.shutdown()


def test_the_daemon_hands_the_interpreter_over_promptly(tmp_path, daemon_factory):
    sys.setswitchinterval(0.005)                    # Python's default
    try:
        daemon_factory(config_for(tmp_path, tmp_path / "absent"))
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL_S)
    finally:
        sys.setswitchinterval(SWITCH_INTERVAL_S)    # as tests/conftest.py set it


def test_absent_device_is_retried_then_streams(tmp_path, daemon_factory):
    path = tmp_path / "later"
    daemon = daemon_factory(config_for(tmp_path, path))
    device = daemon.devices["front"]
    wait_for(lambda: device.state == "BACKOFF", 5, "BACKOFF")
    assert "no such device" in device.last_error
    wait_for(lambda: daemon.supervisors[0].attempts >= 3, 5, "retries")
    twin = MaxbotixTwin("front", PtyLine(str(path)), MODELS["LV"], WALL,
                        Beam(Pose2D(), 0.5, 6.0), faults=FaultPlan(garbage_on_plug=False))
    twin.start()
    try:
        wait_for(lambda: device.state == "STREAMING", 5, "STREAMING")
        wait_for(lambda: device.published >= 3, 5, "published readings")
        snap = device.snapshot()
        assert snap["connected"] and snap["frames_good"] >= 3 and snap["age_s"] < 1
        # the supervisor's thread carries the device's name where top -H reads it
        with open(f"/proc/self/task/{daemon.supervisors[0].native_id}/comm") as comm:
            assert comm.read().strip() == "front"
    finally:
        twin.close()


class Socket:
    def __init__(self, path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.setblocking(False)

    def drain(self):
        out = []
        while True:
            try:
                out.append(self.sock.recv(4096).decode())
            except BlockingIOError:
                return out


def test_watchdog_is_fed_only_while_healthy(tmp_path, daemon_factory):
    path = str(tmp_path / "notify")
    listener = Socket(path)
    notifier = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "4000000"})
    assert notifier.watchdog_s == 4.0
    try:
        daemon = daemon_factory(config_for(tmp_path, tmp_path / "absent"), notifier)
        # READY=1 waits for the first attempt to settle (here: the absent device backs off)
        wait_for(lambda: daemon.devices["front"].state == "BACKOFF", 5, "the first attempt")
        daemon._tick()
        daemon._tick()
        sent = listener.drain()
        assert any("READY=1" in m for m in sent)
        assert "WATCHDOG=1" in sent   # healthy though the device is absent: the loop turns
        daemon.supervisors[0].heartbeat = time.monotonic() - 60   # a stuck supervisor thread
        assert not daemon.healthy()
        daemon._tick()
        sent = listener.drain()
        assert sent and all("WATCHDOG=1" not in m for m in sent)
        assert any(m.startswith("STATUS=") for m in sent)
    finally:
        listener.sock.close()


def test_abstract_notify_socket_names():
    assert Notifier({"NOTIFY_SOCKET": "@sd"}).address == "\0sd"
    assert not Notifier({}).enabled
    assert Notifier({}).notify(READY=1) is False


def test_temperature_stream_overrides_the_configured_value(tmp_path, daemon_factory):
    config = config_for(tmp_path, tmp_path / "absent", temperature_key="env/air/temperature")
    daemon = daemon_factory(config)
    feed = daemon.temperatures["front"]
    assert feed() == 20.0
    with open_session(config.bus, as_tool=True, wait_s=20) as session:
        publisher = StreamPublisher(session, "env/air/temperature", messages.TEMPERATURE)

        def publish_and_check():
            publisher.publish(messages.Temperature(header=messages.header(0, "air"),
                                                   temperature=35.0, variance=0.0), 0)
            return feed.samples > 0

        wait_for(publish_and_check, 10, "a temperature sample")
        publisher.close()
    assert math.isclose(feed(), 35.0)


def test_a_silent_sensor_is_not_counted_as_reconnecting(tmp_path, daemon_factory):
    path = tmp_path / "mute"
    line = PtyLine(str(path))   # the port exists, nothing ever talks on it
    try:
        daemon = daemon_factory(config_for(tmp_path, path, stale_timeout_s=0.2,
                                           reopen_after_s=0.1))
        wait_for(lambda: daemon.supervisors[0].attempts >= 3, 10, "reopen attempts")
        snap = daemon.devices["front"].snapshot()
        assert snap["reconnects"] == 0 and snap["frames_good"] == 0
        assert "silent" in snap["last_error"] or "no data" in snap["last_error"]
    finally:
        line.close()


def test_ports_are_closed_at_shutdown(tmp_path):
    import serial

    path = tmp_path / "port"
    twin = MaxbotixTwin("front", PtyLine(str(path)), MODELS["LV"], WALL,
                        Beam(Pose2D(), 0.5, 6.0), faults=FaultPlan(garbage_on_plug=False))
    twin.start()
    daemon = robot_daemon(config_for(tmp_path, path))
    daemon.start()
    try:
        wait_for(lambda: daemon.devices["front"].state == "STREAMING", 10, "STREAMING")
        with pytest.raises(serial.SerialException):   # the daemon holds it exclusively
            serial.Serial(str(path), exclusive=True).close()
    finally:
        daemon.shutdown()
    serial.Serial(str(path), exclusive=True).close()   # free again
    twin.close()
