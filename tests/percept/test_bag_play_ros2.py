"""``percept play`` with ``[ros2] enabled = true``: a recording of a sonar twin back on its
rmw_zenoh topic, seen as a ROS 2 machine would see it: the graph's tokens and the samples
read with the test-side graph reader (:mod:`tests.ros2_graph`), decoded with rosbags, the
attachments' sequence numbers, stamps and GID, and the CDR bytes against the bag's."""

from __future__ import annotations

import signal
import subprocess
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

from acquisition.config import parse as parse_daemon
from bus import messages, ros2
from bus.session import open_session
from percept.bag.player import Player, bag_files
from percept.bag.recorder import Recorder
from percept.config import load
from percept.robot import robot_daemon
from tests.conftest import free_port, wait_for
from tests.percept.test_bag_record_play import _percept
from tests.ros2_graph import JAZZY, TopicEcho, data_key, graph
from tests.ros2_graph import attachment as ros_attachment

SONAR = {"name": "sonar_front", "kind": "maxbotix", "model": "HRLV", "twin": True,
         "mount": [0.2, 0.0, 0.0]}
TOPIC = "/sonar_front/range"
RANGES = 30             # recorded range messages (~3 s of the twin)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """(prefix, bag, the recorded (CDR bytes, sequence, log time) of the sonar's range key
    and the count of its diagnostics): a sonar twin recorded by a recorder on a client
    session of an in-process daemon ([ros2] off: the bag holds percept keys only)."""
    tmp = tmp_path_factory.mktemp("ros2play")
    prefix = f"p{free_port()}"
    config = parse_daemon({"bus": {"prefix": prefix,
                                   "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                           "sim": {"link_dir": str(tmp / "links")}, "device": [SONAR]},
                          str(tmp / "inline.toml"))
    daemon = robot_daemon(config)
    daemon.start()
    session = open_session(config.bus, as_tool=True, wait_s=20)
    range_key = f"{prefix}/maxbotix/sonar_front/range"
    recorder = Recorder(session, tmp / "bag", [f"{prefix}/**"], prefix)
    recorder.start()
    try:
        wait_for(lambda: range_key in recorder.streams
                 and recorder.streams[range_key].messages >= RANGES, 60,
                 f"{RANGES} range messages recorded")
    finally:
        recorder.stop()
        session.close()
        daemon.shutdown()
    assert recorder.dropped == 0 and recorder.error is None
    ranges, diagnostics = [], 0
    for file in bag_files(tmp / "bag"):
        with open(file, "rb") as handle:
            for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
                key = channel.metadata["percept_key"]
                if key == range_key:
                    ranges.append((message.data, message.sequence, message.log_time))
                elif key.endswith("/diagnostics"):
                    diagnostics += 1
    assert len(ranges) >= RANGES and diagnostics >= 1
    return prefix, tmp / "bag", ranges, diagnostics


def _ros2_config(tmp_path: Path, prefix: str) -> Path:
    """A config file as a user writes one for play: its [bus] and [ros2] enabled."""
    path = tmp_path / "play.toml"
    path.write_text(f'[bus]\nprefix = "{prefix}"\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
                    "\n[ros2]\nenabled = true\n")
    return path


def _entities(client, zid: str | None = None):
    """The graph's node and publisher tokens of one zid (any, with None), once the node's
    token and both topics' MP tokens are there (tokens arrive in no promised order)."""
    entities = [e for e in graph(client) if zid is None or e.zid == zid]
    topics = {e.topic for e in entities if e.kind == "MP"}
    if not ({TOPIC, "/diagnostics"} <= topics and any(e.kind == "NN" for e in entities)):
        return None
    return entities


def _check_graph(entities, zid: str):
    """The player's node token and its topics' MP tokens; returns the range topic's."""
    nodes = [e for e in entities if e.kind == "NN"]
    assert [(n.node, n.namespace, n.zid) for n in nodes] == [("percept", "/", zid)]
    node = nodes[0]
    assert node.node_id == node.entity_id
    topics = {e.topic: e for e in entities if e.kind == "MP"}
    # the range stream on its topic, every device's diagnostics on /diagnostics
    assert set(topics) == {TOPIC, "/diagnostics"}
    entity = topics[TOPIC]
    assert entity.type_name == "sensor_msgs::msg::dds_::Range_"
    assert entity.type_hash == JAZZY.hash_rihs01("sensor_msgs/msg/Range")
    assert (entity.zid, entity.node_id, entity.node) == (zid, node.node_id, "percept")
    assert entity.entity_id != node.entity_id
    assert topics["/diagnostics"].type_name == "diagnostic_msgs::msg::dds_::DiagnosticArray_"
    # a replay waits for a slow subscriber: KEEP_ALL, published as rmw_zenoh does it (BLOCK)
    qos = ros2.parse_qos(entity.qos)
    assert (qos.reliability, qos.durability, qos.history) == (
        ros2.RELIABLE, ros2.VOLATILE, ros2.KEEP_ALL)
    return entity, topics["/diagnostics"]


class _Raw:
    """The raw samples of a key: (CDR bytes, attachment bytes)."""

    def __init__(self, session, key: str) -> None:
        self.samples: list[tuple[bytes, bytes | None]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        att = sample.attachment
        with self.lock:
            self.samples.append((sample.payload.to_bytes(),
                                 None if att is None else att.to_bytes()))

    def __len__(self) -> int:
        with self.lock:
            return len(self.samples)

    def close(self) -> None:
        self.sub.undeclare()


def _check_sample(message, att, recorded_log_time):
    assert message.header.frame_id == "sonar_front" and message.radiation_type == 0
    stamp = message.header.stamp.sec * 10**9 + message.header.stamp.nanosec
    assert att[1] == stamp == recorded_log_time          # the acquisition time


def test_play_with_ros2_puts_the_recording_on_its_ros_topics(recording, tmp_path):
    prefix, bag, ranges, diagnostics = recording
    config = load(str(_ros2_config(tmp_path, prefix)))       # what `percept play --config` reads
    assert config.bus.ros2.enabled
    session = open_session(config.bus)
    client = open_session(config.bus, as_tool=True, wait_s=20)
    player = None
    echoes: list = []
    try:
        player = Player(session, bag, rate=4.0, prefix=config.bus.prefix, ros2=config.bus.ros2)
        zid = str(session.zid())
        entity, diag_entity = _check_graph(
            wait_for(lambda: _entities(client, zid), 20, "the player's ROS 2 tokens"), zid)
        echo = TopicEcho(client, 0, entity)
        diag = TopicEcho(client, 0, diag_entity)
        raw = _Raw(client, data_key(0, entity))
        echoes += [echo, diag, raw]
        # the mirrors put nothing until a subscriber matches them
        mirrors = {p.topic: p for p in player.node.publishers}
        assert set(mirrors) == {TOPIC, "/diagnostics"}
        wait_for(lambda: all(p.matching for p in mirrors.values()), 10,
                 "the ROS subscribers to match")
        stats = player.run()
        got = echo.wait(len(ranges), timeout=30)
        diag_got = diag.wait(diagnostics, timeout=30)
        wait_for(lambda: len(raw) >= len(ranges), 30, "the raw samples")
    finally:
        for e in echoes:
            e.close()
        if player is not None:
            player.close()
        client.close()
        session.close()
    assert stats.messages >= len(ranges) + diagnostics
    # every recorded range, decoded with rosbags, in order, with its recorded number, stamp
    assert len(got) == len(raw.samples) == len(ranges)
    assert [a[0] for _, a in got] == [seq for _, seq, _ in ranges]      # as recorded
    for (message, att), (_, _, log_time) in zip(got, ranges, strict=True):
        _check_sample(message, att, log_time)
    # one GID for the topic, the one rmw_zenoh derives from its MP token
    assert {a[2] for _, a in got} == {ros2.gid_of(entity.key)}
    # the same CDR bytes as recorded, each with a 33-byte attachment
    for (payload, att), (data, seq, log_time) in zip(raw.samples, ranges, strict=True):
        assert payload == data
        assert att is not None and len(att) == 33
        assert ros_attachment(att) == (seq, log_time, ros2.gid_of(entity.key))
    # the diagnostics on /diagnostics, decoded, one GID (the /diagnostics token's)
    assert len(diag_got) == diagnostics
    assert all(m.__msgtype__ == messages.DIAGNOSTIC_ARRAY for m, _ in diag_got)
    assert {a[2] for _, a in diag_got} == {ros2.gid_of(diag_entity.key)}
    assert [a[0] for _, a in diag_got] == list(range(1, diagnostics + 1))   # the topic's own
    assert any(s.name.endswith("sonar_front") for m, _ in diag_got for s in m.status)


def test_percept_play_command_with_ros2(recording, tmp_path):
    """The command with the config file, looping: the tokens, and every sample on the range
    topic is a recorded one (bytes, number, stamp), in the recording's order, one GID."""
    prefix, bag, ranges, _ = recording
    config_path = _ros2_config(tmp_path, prefix)
    config = load(str(config_path))
    by_seq = {seq: (data, log_time) for data, seq, log_time in ranges}
    order = [seq for _, seq, _ in ranges]
    player = _percept("play", str(bag), "--config", str(config_path), "--rate", "4",
                      "--loop", stderr=subprocess.PIPE, text=True)
    echo = raw = None
    try:
        client = open_session(config.bus, as_tool=True, wait_s=20)
        try:
            entities = wait_for(lambda: _entities(client), 20, "the player's ROS 2 tokens")
            zids = {e.zid for e in entities if e.kind == "NN"}
            assert len(zids) == 1
            entity, _ = _check_graph(entities, zids.pop())
            echo = TopicEcho(client, 0, entity)
            raw = _Raw(client, data_key(0, entity))
            # more than one pass's worth, from wherever the first pass stood
            got = echo.wait(len(ranges) + 5, timeout=60)
            wait_for(lambda: len(raw) >= len(ranges) + 5, 30, "the raw samples")
        finally:
            if echo is not None:
                echo.close()
            if raw is not None:
                raw.close()
            client.close()
        player.send_signal(signal.SIGINT)
        _, err = player.communicate(timeout=30)
    finally:
        if player.poll() is None:
            player.kill()
            player.communicate()
    assert player.returncode == 0, err
    assert "played" in err
    assert len(got) >= len(ranges) + 5
    seqs = [a[0] for _, a in got]
    for previous, seq in zip(seqs, seqs[1:], strict=False):
        # the next recorded number, or the first again on a new pass
        assert seq == order[(order.index(previous) + 1) % len(order)], (previous, seq)
    for message, att in got:
        _check_sample(message, att, by_seq[att[0]][1])
    assert {a[2] for _, a in got} == {ros2.gid_of(entity.key)}
    for payload, att in raw.samples:
        seq, stamp, gid = ros_attachment(att)
        assert (payload, stamp) == by_seq[seq] and gid == ros2.gid_of(entity.key)
