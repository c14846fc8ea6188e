"""``percept view`` read by Foxglove's own client library: ``@foxglove/ws-protocol``'s
``FoxgloveClient`` in Node (``tests/foxglove_node/view_client.mjs``), over an in-process
daemon with twins; what it received is decoded here with rosbags from the advertised
schema alone. Needs ``node`` and ``npm ci --prefix tests/foxglove_node``."""

from __future__ import annotations

import base64
import json
import math
import shutil
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets")

from tests.percept.test_view import LIDAR, SONAR, decode, viewer  # noqa: E402, F401

NODE_DIR = Path(__file__).resolve().parents[1] / "foxglove_node"
SCRIPT = NODE_DIR / "view_client.mjs"


def node_or_skip() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    if not (NODE_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        pytest.skip("tests/foxglove_node/node_modules missing: run "
                    "'npm ci --prefix tests/foxglove_node'")
    return node


def test_foxglove_client_library_reads_the_streams_and_the_mounts(viewer):  # noqa: F811
    node = node_or_skip()
    _, _, bridge = viewer([SONAR, LIDAR])
    done = subprocess.run([node, str(SCRIPT), f"ws://127.0.0.1:{bridge.port}",
                           "/sonar_front/range", "/tf_static"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    result = json.loads(done.stdout.splitlines()[-1])
    assert result["protocol"] == "foxglove.sdk.v1"
    assert result["serverInfo"]["name"].startswith("percept ")
    channels = {c["topic"]: c for c in result["channels"]}
    assert {"/sonar_front/range", "/lidar_front/scan", "/diagnostics", "/tf_static"} <= \
        set(channels)
    assert all(c["schemaEncoding"] == "ros2msg" and c["encoding"] == "cdr"
               for c in channels.values())

    sonar = result["messages"]["/sonar_front/range"]
    message = decode(channels["/sonar_front/range"], base64.b64decode(sonar["payload"]))
    assert message.header.frame_id == "sonar_front" and message.range > 0
    assert int(sonar["timestamp"]) == message.header.stamp.sec * 10**9 + \
        message.header.stamp.nanosec

    tf = decode(channels["/tf_static"],
                base64.b64decode(result["messages"]["/tf_static"]["payload"]))
    mounts = {t.child_frame_id: t.transform for t in tf.transforms}
    assert (mounts["sonar_front"].translation.x, mounts["sonar_front"].translation.y) == (
        0.20, 0.05)
    q = mounts["sonar_front"].rotation
    assert math.degrees(2 * math.atan2(q.z, q.w)) == pytest.approx(30.0)
