"""The daemon with ``[ros2] enabled`` over twins, seen as a ROS 2 machine running rmw_zenoh
would see it: read with the test-side graph reader (:mod:`tests.ros2_graph`, written from
rmw_zenoh's design document), decoded with rosbags."""

from __future__ import annotations

import queue

import pytest
import zenoh

from acquisition.config import ConfigError, parse
from bus import messages, ros2
from tests.conftest import free_port, wait_for
from tests.ros2_graph import JAZZY, TopicEcho, graph
from tests.ros2_graph import parse as parse_entity

SONAR = {"name": "sonar_front", "kind": "maxbotix", "model": "LV", "twin": True,
         "reconnect_min_s": 0.05, "reconnect_max_s": 0.2}


def config(tmp_path, *devices, ros2_table=None):
    data = {"bus": {"prefix": f"r{free_port()}", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
            "ros2": {"enabled": True, **(ros2_table or {})},
            "sim": {"link_dir": str(tmp_path / "links")},
            "device": list(devices)}
    return parse(data, str(tmp_path / "robot.toml"))


def test_a_range_stream_is_a_ros_topic_with_its_graph(tmp_path, daemon_and_client):
    cfg = config(tmp_path, SONAR)
    daemon, client = daemon_and_client(cfg)
    wait_for(lambda: daemon.devices["sonar_front"].state == "STREAMING", 15, "streaming")

    def both_topics():      # the state changes just before the topic's token is declared
        found = graph(client)
        mp = {e.topic for e in found if e.kind == "MP"}
        return found if {"/sonar_front/range", "/diagnostics"} <= mp else None

    entities = wait_for(both_topics, 15, "the topics' tokens")
    nodes = [e for e in entities if e.kind == "NN"]
    assert [(n.node, n.namespace) for n in nodes] == [("percept", "/")]
    node = nodes[0]
    assert node.node_id == node.entity_id
    topics = {e.topic: e for e in entities if e.kind == "MP"}
    assert set(topics) == {"/sonar_front/range", "/diagnostics"}
    entity = topics["/sonar_front/range"]
    assert entity.type_name == "sensor_msgs::msg::dds_::Range_"
    assert entity.type_hash == JAZZY.hash_rihs01("sensor_msgs/msg/Range")
    assert (entity.zid, entity.node_id, entity.node) == (node.zid, node.node_id, "percept")
    assert entity.zid == str(daemon.session.zid())
    qos = ros2.parse_qos(entity.qos)
    assert (qos.reliability, qos.durability, qos.history) == (
        ros2.RELIABLE, ros2.VOLATILE, ros2.KEEP_LAST)

    echo = TopicEcho(client, 0, entity)
    try:
        got = echo.wait(8)
    finally:
        echo.close()
    assert len(got) >= 8
    seqs = [a[0] for _, a in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))      # +1 per message
    gids = {a[2] for _, a in got}
    assert gids == {ros2.gid_of(entity.key)}                      # as rmw_zenoh derives it
    for message, (_, stamp, _) in got:
        assert message.radiation_type == 0                        # ULTRASOUND
        assert message.header.frame_id == "sonar_front"
        assert stamp == message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
        assert message.range > 0

    diagnostics = TopicEcho(client, 0, topics["/diagnostics"])
    try:
        arrays = diagnostics.wait(1)
    finally:
        diagnostics.close()
    assert any(s.name.endswith("sonar_front") for m, _ in arrays for s in m.status)


def test_a_topics_token_lives_while_its_device_streams(tmp_path, daemon_and_client):
    cfg = config(tmp_path, SONAR, ros2_table={"namespace": "/robot1", "domain_id": 7})
    daemon, client = daemon_and_client(cfg)
    events: queue.Queue = queue.Queue()
    listener = client.liveliness().declare_subscriber("@ros2_lv/7/**/MP/**", events.put,
                                                      history=True)

    def next_topic_event():
        while True:
            sample = events.get(timeout=15)
            entity = parse_entity(str(sample.key_expr))
            if entity.topic == "/robot1/sonar_front/range":
                return sample.kind

    try:
        assert next_topic_event() == zenoh.SampleKind.PUT
        daemon.twins.by_device["sonar_front"].twin.unplug()
        assert next_topic_event() == zenoh.SampleKind.DELETE
        assert daemon.devices["sonar_front"].state != "STREAMING"
        names = {(e.kind, e.namespace, e.node) for e in graph(client, 7)}
        assert ("NN", "/robot1", "percept") in names        # the node stays
        daemon.twins.by_device["sonar_front"].twin.replug()
        assert next_topic_event() == zenoh.SampleKind.PUT
    finally:
        listener.undeclare()


def test_nothing_on_ros_keys_when_ros2_is_off(tmp_path, daemon_and_client):
    data = {"bus": {"prefix": f"r{free_port()}", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
            "sim": {"link_dir": str(tmp_path / "links")}, "device": [SONAR]}
    cfg = parse(data, str(tmp_path / "robot.toml"))
    daemon, client = daemon_and_client(cfg)
    wait_for(lambda: daemon.devices["sonar_front"].state == "STREAMING", 15, "streaming")
    assert graph(client, timeout=1.0) == []


def test_a_device_name_that_is_no_ros_name_is_refused_with_ros2_on(tmp_path):
    bad = {**SONAR, "name": "sonar-front"}
    with pytest.raises(ConfigError) as caught:
        config(tmp_path, bad)
    error = caught.value
    assert (error.path, error.device, error.key) == (str(tmp_path / "robot.toml"),
                                                     "sonar-front", "name")
    data = {"bus": {}, "device": [bad]}                     # fine with [ros2] off
    assert parse(data, "robot.toml").devices[0].name == "sonar-front"


def test_the_mirror_puts_nothing_until_a_subscriber_matches(tmp_path, daemon_and_client):
    cfg = config(tmp_path, SONAR)
    daemon, client = daemon_and_client(cfg)
    mirror = daemon.devices["sonar_front"].publishers["range"].mirror
    wait_for(lambda: daemon.devices["sonar_front"].state == "STREAMING", 15, "streaming")
    assert mirror.matching is False
    subscriber = client.declare_subscriber(mirror.key, lambda s: None)
    try:
        wait_for(lambda: mirror.matching, 10, "the matching listener")
    finally:
        subscriber.undeclare()
    wait_for(lambda: not mirror.matching, 10, "no subscriber")
    assert messages.type_hash(messages.RANGE) in mirror.key


def test_status_lists_the_ros_subscribers_of_each_topic(tmp_path, daemon_and_client):
    from acquisition.console import format_status

    cfg = config(tmp_path, SONAR)
    daemon, client = daemon_and_client(cfg)
    wait_for(lambda: daemon.devices["sonar_front"].state == "STREAMING", 15, "streaming")
    # what `ros2 topic echo /sonar_front/range` declares (design.md: an MS token of its
    # node, here /_ros2cli_1234 with ids 0 and 12, sensor-data QoS), and a key that is none
    range_hash = JAZZY.hash_rihs01("sensor_msgs/msg/Range")
    echo_token = ("@ros2_lv/0/aa11/0/12/MS/%/%/_ros2cli_1234/%sonar_front%range/"
                  f"sensor_msgs::msg::dds_::Range_/{range_hash}/2::,5:,:,:,,")
    tokens = [client.liveliness().declare_token(echo_token),
              client.liveliness().declare_token("@ros2_lv/0/junk")]
    try:
        def subscribers():
            topics = {t["topic"]: t for t in daemon.status()["ros2"]["topics"]}
            return topics["/sonar_front/range"]["subscribers"]

        wait_for(lambda: subscribers() == ["/_ros2cli_1234"], 10, "the subscriber's token")
        wait_for(lambda: daemon.ros2_graph.ignored >= 1, 10, "the junk key")
        status = daemon.status()
        assert status["ros2"]["node"] == "percept"
        assert any(t["topic"] == "/diagnostics" and t["alive"] for t in status["ros2"]["topics"])
        text = "\n".join(format_status(status))
        assert "/sonar_front/range <- /_ros2cli_1234" in text
        assert all(t.node != "junk" for t in daemon.ros2_graph.entities())   # left out
    finally:
        for token in tokens:
            token.undeclare()
    wait_for(lambda: subscribers() == [], 10, "the token gone")


def test_a_ros_topic_as_a_devices_temperature_input(tmp_path, daemon_and_client):
    """``temperature_key = "ros2:/ambient/temperature"``: the daemon reads the ROS topic from
    its rmw_zenoh key, as a ROS node publishing sensor_msgs/Temperature puts it (no encoding,
    the 33-byte attachment)."""
    from bus import attachment

    sonar = {**SONAR, "temperature_key": "ros2:/ambient/temperature"}
    cfg = config(tmp_path, sonar, ros2_table={"domain_id": 5})
    daemon, client = daemon_and_client(cfg)
    key = ros2.data_key(5, "/ambient/temperature", messages.TEMPERATURE,
                        JAZZY.hash_rihs01(messages.TEMPERATURE))
    publisher = client.declare_publisher(key)
    feed = daemon.temperatures["sonar_front"]
    message = messages.TYPESTORE.types[messages.TEMPERATURE](
        header=messages.header(1, "room"), temperature=31.5, variance=0.0)
    payload = messages.serialize(message, messages.TEMPERATURE)
    seq = 0

    def sent_and_read():
        nonlocal seq
        seq += 1
        publisher.put(payload, attachment=attachment.encode(seq, 1, bytes(16)))
        return feed.samples > 0

    wait_for(sent_and_read, 10, "the temperature from the ROS topic")
    assert feed() == 31.5
    publisher.undeclare()


@pytest.mark.parametrize("spec", ["ros2:ambient", "ros2:/a-b", "ros2:/"])
def test_a_bad_ros_topic_input_names_device_and_key(tmp_path, spec):
    with pytest.raises(ConfigError) as caught:
        config(tmp_path, {**SONAR, "temperature_key": spec})
    assert (caught.value.device, caught.value.key) == ("sonar_front", "temperature_key")


def test_ros_input_keys_and_types_of_keys():
    assert ros2.input_key("ros2:/ambient/temperature", 3) == "3/ambient/temperature/*/*"
    assert ros2.input_key("robot/**", 3) == "robot/**"
    key = ros2.data_key(0, "/a/b", messages.RANGE, messages.type_hash(messages.RANGE))
    assert ros2.msgtype_of_key(key) == messages.RANGE
    assert messages.msgtype_of(zenoh.Encoding.ZENOH_BYTES, key) == messages.RANGE
    assert ros2.msgtype_of_key("robot/maxbotix/sonar_front/range") is None


def _zenoh(mode, listen, connect, **extra):
    import json

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in extra.items():
        conf.insert_json5(key.replace(".", "/"), json.dumps(value))
    return zenoh.open(conf)


def test_the_daemon_joins_a_ros_system_through_its_router(tmp_path, daemon_and_client):
    """rmw_zenoh's topology (its DEFAULT_RMW_ZENOH_ROUTER_CONFIG / SESSION_CONFIG): a router
    that brokers nothing between peers, and ROS processes as peers connected to it. The
    daemon connects to the router (``[bus] connect``); a peer configured as rmw_zenoh
    configures its sessions sees the graph and the data."""
    router_port = free_port()
    router = _zenoh("router", [f"tcp/127.0.0.1:{router_port}"], [],
                    **{"routing.router.peers_failover_brokering": False})
    peer = None
    try:
        data = {"bus": {"prefix": f"r{free_port()}", "listen": [f"tcp/127.0.0.1:{free_port()}"],
                        "connect": [f"tcp/127.0.0.1:{router_port}"]},
                "ros2": {"enabled": True}, "sim": {"link_dir": str(tmp_path / "links")},
                "device": [SONAR]}
        daemon, _ = daemon_and_client(parse(data, str(tmp_path / "robot.toml")))
        peer = _zenoh("peer", ["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{router_port}"],
                      **{"scouting.gossip.enabled": True, "scouting.gossip.multihop": False})
        wait_for(lambda: any(e.topic == "/sonar_front/range" for e in graph(peer, timeout=1.0)),
                 15, "the topic's token at the ROS peer")
        entity = next(e for e in graph(peer) if e.topic == "/sonar_front/range")
        echo = TopicEcho(peer, 0, entity)
        try:
            got = echo.wait(3)
        finally:
            echo.close()
        assert len(got) >= 3 and all(m.range > 0 for m, _ in got)
    finally:
        if peer is not None:
            peer.close()
        router.close()


def test_congestion_control_follows_the_declared_qos_as_rmw_zenoh_maps_it(tmp_path,
                                                                          daemon_and_client):
    from bus.ros2_node import REPLAY_QOS, STREAM_QOS, Ros2Node

    cfg = config(tmp_path, SONAR)
    _, client = daemon_and_client(cfg)
    node = Ros2Node(client, cfg.bus.ros2, "percept_test")
    try:
        stream = node.publisher("/a/stream", messages.RANGE, STREAM_QOS)
        replay = node.publisher("/a/replay", messages.RANGE, REPLAY_QOS)
        assert stream._publisher.congestion_control == zenoh.CongestionControl.DROP
        assert replay._publisher.congestion_control == zenoh.CongestionControl.BLOCK
        assert replay.token_key.endswith("/::2,:,:,:,,")
    finally:
        node.close()
