"""`percept run` with no config: the built-in simulated robot, every device a twin."""

from __future__ import annotations

import signal

from acquisition.bus import open_session
from acquisition.config import BusConfig, load_default
from tests.conftest import free_port, wait_for
from tests.e2e.procs import Proc


def test_built_in_robot_streams_every_device_and_stops_cleanly():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = Proc("run", "--listen", endpoint)
    names = {f"robot/{d.kind}/{d.name}" for d in load_default().devices}
    try:
        with open_session(BusConfig(listen=(endpoint,)), as_tool=True, wait_s=30) as session:
            def tokens():
                replies = session.liveliness().get("robot/**", timeout=2)
                return {str(r.ok.key_expr) for r in replies if r.ok is not None}

            wait_for(lambda: tokens() == names, 30, "all eight devices streaming")
        assert daemon.stop(signal.SIGTERM) == 0
    finally:
        daemon.close()
