"""A worker with ``[ros2] enabled``: its own node, its outputs as ROS topics, and a ROS topic
as its input (here the daemon's own ``/sonar_front/range``, read from its rmw_zenoh key)."""

from __future__ import annotations

import threading

from bus import messages, ros2
from bus.session import open_session
from percept.config import parse
from percept.robot import robot_daemon
from processing.runner import find_worker
from processing.workers.range_filter import RangeFilterWorker
from tests.conftest import free_port, wait_for
from tests.ros2_graph import TopicEcho, graph


def test_a_worker_reads_a_ros_topic_and_publishes_its_own(tmp_path):
    cfg = parse({
        "bus": {"prefix": f"w{free_port()}", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "ros2": {"enabled": True},
        "sim": {"link_dir": str(tmp_path)},
        "device": [{"name": "sonar_front", "kind": "maxbotix", "model": "LV", "twin": True}],
        "worker": [{"name": "filter", "kind": "range_filter",
                    "inputs": ["ros2:/sonar_front/range"]}],
    }, "inline.toml")
    daemon = robot_daemon(cfg)
    daemon.start()
    worker = RangeFilterWorker(cfg, find_worker(cfg.workers, "filter"))
    stop = threading.Event()
    thread = threading.Thread(target=worker.run, args=(stop,))
    thread.start()
    client = open_session(cfg.bus, as_tool=True, wait_s=20)
    try:
        wait_for(lambda: worker.counters["published"] >= 3, 20, "filtered ranges")
        assert worker.counters["undecodable"] == 0
        assert "sonar_front" in worker.filters            # the topic's device part
        def worker_graph():   # the worker's tokens reach the router in their own time
            found = graph(client)
            return found if any(e.kind == "MP" and e.node == "percept_filter"
                                for e in found) else None

        entities = wait_for(worker_graph, 15, "the worker's tokens")
        nodes = {e.node for e in entities if e.kind == "NN"}
        assert nodes == {"percept", "percept_filter"}
        outputs = {e.topic: e for e in entities if e.kind == "MP" and e.node == "percept_filter"}
        assert list(outputs) == ["/processing/filter/sonar_front/range"]
        echo = TopicEcho(client, 0, outputs["/processing/filter/sonar_front/range"])
        try:
            got = echo.wait(3)
        finally:
            echo.close()
        assert got and all(a[2] == ros2.gid_of(outputs[e].key) for e in outputs
                           for _, a in got)
        assert all(m.header.frame_id == "sonar_front" for m, _ in got)
        assert messages.type_hash(messages.RANGE) == outputs[
            "/processing/filter/sonar_front/range"].type_hash
    finally:
        client.close()
        stop.set()
        thread.join(timeout=10)
        daemon.shutdown()


def test_worker_ros_inputs_are_checked_by_the_config():
    import pytest

    from bus.errors import ConfigError

    base = {"ros2": {"enabled": True}, "device": []}
    with pytest.raises(ConfigError) as caught:
        parse({**base, "worker": [{"name": "filter", "kind": "range_filter",
                                    "inputs": ["robot/**", "ros2:sonar"]}]}, "w.toml")
    assert (caught.value.device, caught.value.key) == ("filter", "inputs[1]")
    with pytest.raises(ConfigError) as caught:
        parse({**base, "worker": [{"name": "map", "kind": "sonar_map",
                                    "pose_key": "ros2:/odom"}]}, "w.toml")
    assert (caught.value.device, caught.value.key) == ("map", "pose_key")
    with pytest.raises(ConfigError) as caught:
        parse({**base, "worker": [{"name": "my-filter", "kind": "range_filter"}]}, "w.toml")
    assert (caught.value.device, caught.value.key) == ("my-filter", "name")
