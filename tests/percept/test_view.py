"""``percept view`` (:mod:`percept.foxglove_bridge`) read by a WebSocket client written from
the Foxglove WebSocket protocol's specification (foxglove/ws-protocol ``docs/spec.md``:
``serverInfo``, ``advertise``, ``subscribe``, binary Message Data = opcode 0x01, u32
subscription id, u64 timestamp [ns], payload, little-endian), over an in-process daemon
with twins. Messages are decoded with a rosbags typestore built from nothing but the
advertised ``ros2msg`` schema text, as Foxglove does."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import threading
from typing import Any

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

import zenoh  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from acquisition.config import parse  # noqa: E402
from bus import attachment, messages  # noqa: E402
from bus.session import open_session  # noqa: E402
from percept.foxglove_bridge import (  # noqa: E402
    RANGE_CONES_TOPIC,
    ClientState,
    DropOldest,
    FoxgloveBridge,
    Item,
    Stream,
    msgdef,
    range_cone,
    stream_topic,
)
from percept.robot import robot_daemon  # noqa: E402
from tests.conftest import free_port, wait_for  # noqa: E402

SPEC_PROTOCOL, SDK_PROTOCOL = "foxglove.websocket.v1", "foxglove.sdk.v1"
SONAR = {"name": "sonar_front", "kind": "maxbotix", "model": "LV", "twin": True,
         "mount": [0.20, 0.05, 30.0], "reconnect_min_s": 0.05, "reconnect_max_s": 0.2}
LIDAR = {"name": "lidar_front", "kind": "sick_lms", "twin": True, "mount": [0.10, 0.0, 0.0]}
CAMERA = {"name": "cam", "kind": "framegrabber", "twin": True, "mount": [0.1, 0.0, 0.0]}
IR = {"name": "ir_left", "kind": "ir_ranger", "model": "GP2Y0A21", "adc": "mcp3008",
      "spi_device": "0.0", "channel": "voltage0", "vref_v": 3.3, "twin": True,
      "mount": [0.0, 0.12, 90.0]}


def make_config(tmp_path, *devices, prefix=None, listen=None):
    data = {"bus": {"prefix": prefix or f"v{free_port()}",
                    "listen": [listen or f"tcp/127.0.0.1:{free_port()}"]},
            "ros2": {"enabled": True},
            "sim": {"link_dir": str(tmp_path / "links")}, "device": list(devices)}
    return parse(data, str(tmp_path / "robot.toml"))


@pytest.fixture
def viewer(tmp_path):
    """``start(daemon_devices, bridge_devices=None, **bridge_kwargs) -> (daemon, client
    session, bridge)``: a daemon over twins, and a bridge on a free port as its Zenoh
    client (its config may name devices the daemon does not run, for test-made streams)."""
    made: list = []

    def start(devices, bridge_devices=None, **kwargs):
        cfg = make_config(tmp_path, *devices)
        daemon = robot_daemon(cfg)
        made.append(daemon)
        daemon.start()
        client = open_session(cfg.bus, as_tool=True, wait_s=20)
        made.append(client)
        bridge_cfg = cfg if bridge_devices is None else make_config(
            tmp_path, *bridge_devices, prefix=cfg.bus.prefix, listen=cfg.bus.listen[0])
        bridge = FoxgloveBridge(bridge_cfg, client, port=0, **kwargs)
        made.append(bridge)
        bridge.start()
        return daemon, client, bridge

    yield start
    for thing in reversed(made):
        if isinstance(thing, FoxgloveBridge | zenoh.Session):
            thing.close()
        else:
            thing.shutdown()


# --- a client written from the specification -------------------------------------------
class SpecClient:
    """A Foxglove WebSocket client: JSON text frames for control, binary for data."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}        # topic -> advertised channel
        self.subscriptions: dict[int, str] = {}    # subscription id -> topic
        self.data: list[tuple[str, int, bytes]] = []   # (topic, timestamp ns, payload)

    @classmethod
    async def connect(cls, port: int, protocols=(SPEC_PROTOCOL, SDK_PROTOCOL)) -> SpecClient:
        ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=list(protocols),
                                      max_size=None)
        return cls(ws)

    def handle(self, frame: str | bytes) -> None:
        if isinstance(frame, bytes):
            opcode, sub_id, timestamp = struct.unpack_from("<BIQ", frame)
            assert opcode == 0x01                                    # Message Data
            self.data.append((self.subscriptions[sub_id], timestamp, frame[13:]))
            return
        message = json.loads(frame)
        if message["op"] == "serverInfo":
            self.server_info = message
        elif message["op"] == "advertise":
            for channel in message["channels"]:
                self.channels[channel["topic"]] = channel

    async def until(self, condition, timeout: float = 20.0) -> None:
        async def loop():
            while not condition():
                self.handle(await self.ws.recv())
        await asyncio.wait_for(loop(), timeout)

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub_id = len(self.subscriptions) + 1
            self.subscriptions[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def unsubscribe(self, topic: str) -> None:
        ids = [i for i, t in self.subscriptions.items() if t == topic]
        await self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": ids}))

    def payloads(self, topic: str) -> list[tuple[int, bytes]]:
        return [(t, p) for top, t, p in self.data if top == topic]


def schema_typestore(channel: dict) -> Any:
    """A typestore made only from an advertised ``ros2msg`` schema: the type's definition,
    then ``====`` lines and ``MSG: pkg/Type`` sections of its dependencies."""
    assert channel["schemaEncoding"] == "ros2msg" and channel["encoding"] == "cdr"
    sections = channel["schema"].split("=" * 80 + "\n")
    types = get_types_from_msg(sections[0], channel["schemaName"])
    for section in sections[1:]:
        head, _, body = section.partition("\n")
        assert head.startswith("MSG: ")
        package, name = head[len("MSG: "):].split("/")
        types.update(get_types_from_msg(body, f"{package}/msg/{name}"))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store


_STORES: dict[tuple[str, str], Any] = {}


def decode(channel: dict, payload: bytes) -> Any:
    """``payload`` decoded with a typestore made from the channel's schema alone (one per
    schema: tests poll their received messages)."""
    key = (channel["schemaName"], channel["schema"])
    if key not in _STORES:
        _STORES[key] = schema_typestore(channel)
    return _STORES[key].deserialize_cdr(payload, channel["schemaName"])


def yaw_of(q: Any) -> float:
    return math.degrees(2 * math.atan2(q.z, q.w))


def run(coro):
    return asyncio.run(coro)


# --- tests --------------------------------------------------------------------------
def test_streams_advertised_with_ros2msg_schemas_and_cdr_forwarded_unchanged(viewer):
    daemon, client, bridge = viewer([SONAR, LIDAR])
    prefix = daemon.config.bus.prefix
    on_bus: list[bytes] = []
    witness = client.declare_subscriber(f"{prefix}/maxbotix/sonar_front/range",
                                        lambda s: on_bus.append(s.payload.to_bytes()))

    async def scenario():
        fox = await SpecClient.connect(bridge.port)
        assert fox.ws.subprotocol == SDK_PROTOCOL     # offered both: the SDK picks its own
        await fox.until(lambda: fox.server_info and {"/sonar_front/range", "/lidar_front/scan",
                                                     "/diagnostics", "/tf_static"}
                        <= set(fox.channels))
        await fox.subscribe("/sonar_front/range", "/tf_static")
        await fox.until(lambda: len(fox.payloads("/sonar_front/range")) >= 5
                        and fox.payloads("/tf_static"))
        await fox.ws.close()
        return fox

    try:
        fox = run(scenario())
    finally:
        witness.undeclare()
    assert fox.server_info["name"] == f"percept {prefix}"
    expected = {"/sonar_front/range": "sensor_msgs/msg/Range",
                "/lidar_front/scan": "sensor_msgs/msg/LaserScan",
                "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
                "/tf_static": "tf2_msgs/msg/TFMessage", "/tf": "tf2_msgs/msg/TFMessage"}
    for topic, msgtype in expected.items():
        channel = fox.channels[topic]
        assert (channel["schemaName"], channel["schemaEncoding"], channel["encoding"]) == (
            msgtype, "ros2msg", "cdr")
        assert channel["schema"] == msgdef(msgtype)
    assert "MSG: std_msgs/Header\n" in fox.channels["/sonar_front/range"]["schema"]

    ranges = fox.payloads("/sonar_front/range")
    for timestamp, payload in ranges:
        assert payload in on_bus                                  # the daemon's bytes
        message = decode(fox.channels["/sonar_front/range"], payload)
        assert message.header.frame_id == "sonar_front"
        assert timestamp == messages.stamp_ns(message.header)    # the acquisition time
        assert message.range > 0

    (_, tf_payload), = fox.payloads("/tf_static")
    tf = {t.child_frame_id: t for t in decode(fox.channels["/tf_static"], tf_payload).transforms}
    assert set(tf) == {"odom", "sonar_front", "lidar_front"}
    assert tf["odom"].header.frame_id == "map"
    sonar = tf["sonar_front"]
    assert sonar.header.frame_id == "base_link"
    assert (sonar.transform.translation.x, sonar.transform.translation.y) == (0.20, 0.05)
    assert yaw_of(sonar.transform.rotation) == pytest.approx(30.0)
    # the scan's +x is the scanner's 0 deg ray, at its right: the mount's yaw is its 90 deg
    assert yaw_of(tf["lidar_front"].transform.rotation) == pytest.approx(-90.0)


def test_only_subscribed_channels_are_fetched_and_sent(viewer):
    daemon, client, bridge = viewer([SONAR])

    async def scenario():
        fox = await SpecClient.connect(bridge.port)
        await fox.until(lambda: "/sonar_front/range" in fox.channels)
        assert "/sonar_front/range" not in bridge._subscribers    # nothing fetched yet
        await fox.subscribe("/diagnostics")
        await fox.until(lambda: fox.payloads("/diagnostics"))
        assert "/sonar_front/range" not in bridge._subscribers
        await fox.subscribe("/sonar_front/range")
        await fox.until(lambda: len(fox.payloads("/sonar_front/range")) >= 3)
        assert "/sonar_front/range" in bridge._subscribers
        await fox.unsubscribe("/sonar_front/range")
        await asyncio.to_thread(wait_for, lambda: "/sonar_front/range" not in
                                bridge._subscribers, 10, "the Zenoh subscriber undeclared")
        await fox.ws.close()
        return fox

    fox = run(scenario())
    assert {topic for topic, _, _ in fox.data} == {"/diagnostics", "/sonar_front/range"}


def test_a_client_offering_both_subprotocols_connects_the_spec_one_alone_does_not(viewer):
    _, _, bridge = viewer([SONAR])

    async def scenario():
        for offered in ([SPEC_PROTOCOL, SDK_PROTOCOL], [SDK_PROTOCOL, SPEC_PROTOCOL]):
            fox = await SpecClient.connect(bridge.port, offered)
            assert fox.ws.subprotocol == SDK_PROTOCOL
            await fox.until(lambda fox=fox: fox.server_info is not None)
            await fox.ws.close()
        # foxglove-sdk 0.30 accepts only its own name; the spec's alone is refused (400)
        with pytest.raises(websockets.exceptions.InvalidStatus):
            await SpecClient.connect(bridge.port, [SPEC_PROTOCOL])

    run(scenario())


def test_tf_from_the_simulations_ground_truth(viewer):
    _, _, bridge = viewer([SONAR])

    async def scenario():
        fox = await SpecClient.connect(bridge.port)
        await fox.until(lambda: "/tf" in fox.channels)
        await fox.subscribe("/tf")
        await fox.until(lambda: len(fox.payloads("/tf")) >= 2)
        await fox.ws.close()
        return fox

    fox = run(scenario())
    for timestamp, payload in fox.payloads("/tf"):
        (transform,) = decode(fox.channels["/tf"], payload).transforms
        assert (transform.header.frame_id, transform.child_frame_id) == ("odom", "base_link")
        assert timestamp == messages.stamp_ns(transform.header)


def image_payload(width: int, height: int, seq: int) -> bytes:
    t = messages.TYPESTORE.types
    import numpy as np

    image = t["sensor_msgs/msg/Image"](
        header=messages.header(seq, "cam"), height=height, width=width, encoding="mono8",
        is_bigendian=0, step=width, data=np.full(width * height, seq % 256, dtype=np.uint8))
    return messages.serialize(image, messages.IMAGE)


class StuckClient:
    """A Foxglove client that subscribes, then never reads again: a raw socket with a small
    receive buffer, the WebSocket handshake and one subscribe frame written by hand."""

    def __init__(self, port: int, topics: list[str]) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.sock.connect(("127.0.0.1", port))
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                           f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SDK_PROTOCOL}"
                           "\r\n\r\n").encode())
        buffer = b""
        channels: dict[str, int] = {}
        while not all(t in channels for t in topics):     # read up to the advertisements
            chunk = self.sock.recv(65536)
            assert chunk, "server closed"
            buffer += chunk
            for topic, channel_id in _advertised(buffer):
                channels[topic] = channel_id
        subscribe = json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i + 1, "channelId": channels[t]} for i, t in enumerate(topics)]}).encode()
        self.sock.sendall(_client_frame(subscribe))

    def close(self) -> None:
        self.sock.close()


def _advertised(buffer: bytes):
    text = buffer.decode("latin-1")
    for start in range(len(text)):
        if text.startswith('{"op":"advertise"', start):
            depth = 0
            for end in range(start, len(text)):
                depth += {"{": 1, "}": -1}.get(text[end], 0)
                if depth == 0:
                    for channel in json.loads(text[start:end + 1])["channels"]:
                        yield channel["topic"], channel["id"]
                    break


def _client_frame(payload: bytes) -> bytes:
    """A masked text frame (RFC 6455 5.2; the mask all zeros keeps the bytes)."""
    assert len(payload) < 65536
    head = bytes([0x81, 0x80 | 126]) + struct.pack(">H", len(payload)) if len(payload) > 125 \
        else bytes([0x81, 0x80 | len(payload)])
    return head + b"\0\0\0\0" + payload


def test_a_viewer_that_never_reads_slows_neither_acquisition_nor_another_viewer(viewer):
    """A stuck viewer is offered far more than any socket buffer holds (32 MiB of images or more);
    meanwhile the daemon keeps publishing (its counters move, no failed put), the bridge's
    callbacks keep queueing, and a reading viewer still gets the newest image."""
    daemon, client, bridge = viewer([SONAR], bridge_devices=[SONAR, CAMERA], image_hz=0)
    prefix = daemon.config.bus.prefix
    key = f"{prefix}/framegrabber/cam/image"
    publisher = client.declare_publisher(key, encoding=messages.encoding(messages.IMAGE),
                                         congestion_control=zenoh.CongestionControl.BLOCK)
    stuck = StuckClient(bridge.port, ["/cam/image", "/sonar_front/range"])
    got_last = threading.Event()
    width, height, count = 1024, 1024, 80                     # 1 MiB a frame
    frames = [image_payload(width, height, seq) for seq in range(1, 3)]

    async def reader(last_seq_box):
        fox = await SpecClient.connect(bridge.port)
        await fox.until(lambda: {"/cam/image", "/sonar_front/range"} <= set(fox.channels))
        await fox.subscribe("/cam/image", "/sonar_front/range")
        await fox.until(lambda: fox.payloads("/sonar_front/range"))
        await asyncio.to_thread(wait_for, lambda: len(bridge.stats()["clients"]) == 2, 10,
                                "both viewers subscribed")
        last_seq_box.append(True)                              # start publishing

        def newest_seen():
            images = fox.payloads("/cam/image")
            return images and images[-1][0] == count
        await fox.until(newest_seen, 60)
        got_last.set()
        last_seq_box.append(bridge.stats())                    # both viewers still there
        await fox.ws.close()
        return fox

    def publish_images(box):
        wait_for(lambda: box, 30, "the reading viewer")
        for seq in range(1, count + 1):
            publisher.put(frames[seq % 2], attachment=attachment.encode(seq, seq, b"\0" * 16))

    box: list = []
    published_before = daemon.devices["sonar_front"].published
    thread = threading.Thread(target=publish_images, args=(box,), daemon=True)
    thread.start()
    try:
        fox = run(reader(box))
        thread.join(30)
        stats = box[-1]
        stuck_id = min(stats["clients"])                        # the stuck one came first
        # every image was offered to the stuck viewer as to the reading one (image_hz=0)
        assert stats["clients"][stuck_id]["images_sent"] >= 32       # >= 32 MiB
        assert got_last.is_set()
        assert fox.payloads("/sonar_front/range")
        publisher_state = daemon.devices["sonar_front"].publishers["range"]
        wait_for(lambda: daemon.devices["sonar_front"].published >= published_before + 5, 15,
                 "the daemon publishing on while a viewer is stuck")
        assert publisher_state.failures == 0
    finally:
        stuck.close()
        publisher.undeclare()


# --- the bridge's parts on their own ---------------------------------------------------
def test_the_queue_drops_its_oldest_and_counts_never_waits():
    queue = DropOldest(max_items=3, max_bytes=10)
    for n in range(5):
        queue.put(Item(f"k{n}", b"x", n))
    assert (queue.dropped, [i.key for i in queue.items]) == (2, ["k2", "k3", "k4"])
    queue.put(Item("big", b"y" * 9, 9))                         # over the byte budget
    assert [i.key for i in queue.items] == ["k4", "big"] and queue.dropped == 4
    assert [i.key for i in queue.take_all()] == ["k4", "big"] and not queue.items
    queue.put(Item("huge", b"z" * 100, 0))                      # one item is always kept
    assert [i.key for i in queue.items] == ["huge"]


class FakeChannel:
    def __init__(self) -> None:
        self.sent: list[tuple[int | None, int]] = []

    def id(self) -> int:
        return 7

    def log(self, payload: bytes, log_time: int, sink_id: int | None = None) -> None:
        self.sent.append((sink_id, log_time))


def test_images_are_throttled_per_client(tmp_path, monkeypatch):
    """At image_hz = 5 a client gets one image per 200 ms whatever another one gets; the
    rest are counted as throttled for that client (a clock the test moves)."""
    cfg = make_config(tmp_path, CAMERA)
    bridge = FoxgloveBridge(cfg, session=None, port=0, image_hz=5.0)
    bridge.clients = {1: ClientState(1, {7}), 2: ClientState(2, {7}), 3: ClientState(3, {99})}
    channel = FakeChannel()
    now = [0]
    monkeypatch.setattr("percept.foxglove_bridge.time.monotonic_ns", lambda: now[0])
    for n in range(25):                                         # 25 frames/s for 1 s
        now[0] = n * 40_000_000
        bridge._deliver_image(channel, Item("k", b"img", n))
    assert [s for s, _ in channel.sent].count(1) == 5
    assert [s for s, _ in channel.sent].count(2) == 5
    assert 3 not in [s for s, _ in channel.sent]                # not subscribed
    assert (bridge.clients[1].images_sent, bridge.clients[1].images_throttled) == (5, 20)
    assert [t for s, t in channel.sent if s == 1] == [0, 5, 10, 15, 20]


def test_a_stuck_pump_never_blocks_the_zenoh_callback(viewer, monkeypatch):
    """With the pump held inside the SDK's log, samples keep being taken from Zenoh and
    the queue drops its oldest (counted): the bus never waits on the viewer."""
    daemon, client, bridge = viewer([SONAR], queue_items=8)
    release = threading.Event()
    entered = threading.Event()
    channel = bridge.channels["/sonar_front/range"]

    class Stuck:
        def __init__(self, inner):
            self.inner = inner

        def id(self):
            return self.inner.id()

        def log(self, *args, **kwargs):
            entered.set()
            release.wait(30)

    bridge.channels["/sonar_front/range"] = Stuck(channel)

    async def scenario():
        fox = await SpecClient.connect(bridge.port)
        await fox.until(lambda: "/sonar_front/range" in fox.channels)
        await fox.subscribe("/sonar_front/range")
        await asyncio.to_thread(wait_for, entered.is_set, 15, "the pump stuck in log")
        queued = bridge.queue.put_count
        await asyncio.to_thread(wait_for, lambda: bridge.queue.put_count >= queued + 20, 20,
                                "samples still taken from Zenoh")
        await fox.ws.close()

    try:
        run(scenario())
    finally:
        release.set()
    assert bridge.queue.dropped >= 20 - 8
    assert daemon.devices["sonar_front"].publishers["range"].failures == 0


def test_topics_follow_the_ros2_mapping(tmp_path):
    ros2 = make_config(tmp_path, SONAR).bus.ros2
    assert stream_topic("robot/maxbotix/sonar_front/range", "robot", ros2) == \
        "/sonar_front/range"
    assert stream_topic("robot/srf02/sonar_rear/diagnostics", "robot", ros2) == "/diagnostics"
    assert stream_topic("robot/processing/odometry/odom", "robot", ros2) == \
        "/processing/odometry/odom"
    assert stream_topic("robot/sim/ground_truth/odom", "robot", ros2) == \
        "/sim/ground_truth/odom"
    assert stream_topic("robot/daemon/status", "robot", ros2) is None
    assert stream_topic("other/maxbotix/sonar_front/range", "robot", ros2) is None
    assert Stream("k", "/cam/image", messages.IMAGE).image


def test_the_layout_names_only_topics_the_built_in_robot_serves():
    """foxglove/percept_layout.json (Foxglove's layout export format: configById, layout)
    shows topics ``percept view`` advertises for the built-in robot."""
    from pathlib import Path

    from percept import config as config_mod
    from percept.foxglove_bridge import device_streams

    path = Path(__file__).resolve().parents[2] / "foxglove" / "percept_layout.json"
    layout = json.loads(path.read_text())
    served = {s.topic for s in device_streams(config_mod.load_default())} | {RANGE_CONES_TOPIC}
    named = set()
    for config in layout["configById"].values():
        named |= set(config.get("topics", {}))
        named |= {config.get("imageMode", {}).get(k) for k in ("imageTopic",
                                                               "calibrationTopic")} - {None}
        named |= {p["value"].split(".")[0] for p in config.get("paths", [])}
        if "topicToRender" in config:
            named.add(config["topicToRender"])

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(
            node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])
    assert "/lidar_front/scan" in named and named <= served


def test_range_cones_are_drawn_from_the_rangers_only_while_subscribed(viewer):
    """A client subscribing to ``/range_cones`` alone gets MarkerArrays (decoded from the
    advertised schema text): one LINE_STRIP per Range sample in the ranger's frame, the arc at
    the range (+inf: max_range, -inf: min_range) across +-field_of_view/2, the Range's stamp.
    The bridge fetches the Range streams for it, without sending them, and stops with the
    last subscription to the cones, but keeps a Range stream a client still watches."""
    daemon, client, bridge = viewer([SONAR, IR])
    prefix = daemon.config.bus.prefix
    frames = {d.name: d.frame_id for d in daemon.config.devices}
    on_bus: dict[tuple[str, int], Any] = {}                 # (frame, stamp) -> the Range

    def witness_range(sample):
        message = messages.deserialize(sample.payload.to_bytes(), messages.RANGE)
        on_bus[message.header.frame_id, messages.stamp_ns(message.header)] = message

    witness = client.declare_subscriber(f"{prefix}/*/*/range", witness_range)
    rangers = {"/sonar_front/range", "/ir_left/range"}

    def cones(fox):
        return [(t, decode(fox.channels[RANGE_CONES_TOPIC], p))
                for t, p in fox.payloads(RANGE_CONES_TOPIC)]

    def devices_seen(fox):
        return [m.ns for _, a in cones(fox) for m in a.markers]

    async def scenario():
        fox = await SpecClient.connect(bridge.port)
        await fox.until(lambda: {RANGE_CONES_TOPIC, *rangers} <= set(fox.channels))
        assert not set(bridge._subscribers)                 # nothing fetched yet
        await fox.subscribe(RANGE_CONES_TOPIC)
        await fox.until(lambda: all(devices_seen(fox).count(d) >= 3
                                    for d in ("sonar_front", "ir_left")))
        assert set(bridge._subscribers) == rangers          # the cones need the rangers
        # a client watching a Range topic too keeps it when the cones go
        await fox.subscribe("/sonar_front/range")
        await fox.until(lambda: fox.payloads("/sonar_front/range"))
        await fox.unsubscribe(RANGE_CONES_TOPIC)
        await asyncio.to_thread(wait_for, lambda: set(bridge._subscribers) ==
                                {"/sonar_front/range"}, 10, "/ir_left/range undeclared")
        await fox.unsubscribe("/sonar_front/range")
        await asyncio.to_thread(wait_for, lambda: not bridge._subscribers, 10,
                                "every Range subscriber undeclared")
        await fox.ws.close()
        return fox

    try:
        fox = run(scenario())
        received = cones(fox)
        keys = {(m.header.frame_id, messages.stamp_ns(m.header))
                      for _, a in received for m in a.markers}
        wait_for(lambda: keys <= set(on_bus), 10, "the witness saw every Range")
    finally:
        witness.undeclare()
    channel = fox.channels[RANGE_CONES_TOPIC]
    assert (channel["schemaName"], channel["schema"]) == (
        "visualization_msgs/msg/MarkerArray", msgdef("visualization_msgs/msg/MarkerArray"))
    assert {topic for topic, _, _ in fox.data} == {RANGE_CONES_TOPIC, "/sonar_front/range"}
    ids: dict[str, set[int]] = {}
    colours: dict[str, set[tuple]] = {}
    for timestamp, array in received:
        (marker,) = array.markers                           # one cone per Range sample
        device = marker.ns
        ids.setdefault(device, set()).add(marker.id)
        assert marker.header.frame_id == frames[device]
        stamp = messages.stamp_ns(marker.header)
        assert timestamp == stamp
        measured = on_bus[marker.header.frame_id, stamp]
        assert (marker.type, marker.action, marker.frame_locked) == (4, 0, True)  # LINE_STRIP
        assert (marker.lifetime.sec, marker.lifetime.nanosec) == (0, 500_000_000)
        expected = measured.range
        if math.isnan(expected):
            continue
        if math.isinf(expected):
            expected = measured.max_range if expected > 0 else measured.min_range
        rgb = (marker.color.r, marker.color.g, marker.color.b)
        colours.setdefault(device, set()).add(tuple(round(c / max(rgb), 3) for c in rgb))
        apex, *arc, back = marker.points
        assert (apex.x, apex.y, back.x, back.y) == (0.0, 0.0, 0.0, 0.0)
        for p in arc:
            assert math.hypot(p.x, p.y) == pytest.approx(expected, abs=1e-3)
        angles = [math.atan2(p.y, p.x) for p in arc]
        assert max(angles) == pytest.approx(measured.field_of_view / 2, abs=1e-6)
        assert min(angles) == pytest.approx(-measured.field_of_view / 2, abs=1e-6)
    assert set(ids) == {"sonar_front", "ir_left"}
    assert all(len(i) == 1 for i in ids.values()) and len(set().union(*ids.values())) == 2
    # one hue per radiation type (+inf only dims it); the test world leaves ir_left at +inf
    assert len(colours["sonar_front"]) == len(colours["ir_left"]) == 1
    assert colours["sonar_front"] != colours["ir_left"]


def _range(value: float, radiation: int = 0) -> Any:
    return messages.Range(header=messages.header(1_700_000_000_123_456_789, "sonar_x"),
                          radiation_type=radiation, field_of_view=math.radians(30.0),
                          min_range=0.2, max_range=6.0, range=value, variance=0.0)


def test_a_range_cone_follows_rep_117():
    """A reading: the arc at the range; +inf: at max_range, dimmer; -inf: at min_range;
    NaN: no arc, a short line along the beam. Ultrasound and infrared differ in colour."""
    half = math.radians(15.0)

    def arc(marker):
        apex, *points, back = marker.points
        assert (apex.x, apex.y, back.x, back.y) == (0.0, 0.0, 0.0, 0.0)
        return points

    finite = range_cone(_range(1.25), "sonar_x", 4)
    assert (finite.ns, finite.id, finite.header.frame_id) == ("sonar_x", 4, "sonar_x")
    assert messages.stamp_ns(finite.header) == 1_700_000_000_123_456_789
    assert (finite.type, finite.frame_locked) == (4, True)
    assert finite.lifetime.sec + finite.lifetime.nanosec * 1e-9 == pytest.approx(0.5)
    points = arc(finite)
    assert len(points) >= 3
    assert all(math.hypot(p.x, p.y) == pytest.approx(1.25, abs=1e-9) for p in points)
    assert math.atan2(points[0].y, points[0].x) == pytest.approx(-half)
    assert math.atan2(points[-1].y, points[-1].x) == pytest.approx(half)
    assert all(p.z == 0.0 for p in finite.points)

    far = range_cone(_range(math.inf), "sonar_x", 4)
    assert all(math.hypot(p.x, p.y) == pytest.approx(6.0) for p in arc(far))
    assert far.color.a < finite.color.a
    assert far.color.r + far.color.g + far.color.b < finite.color.r + finite.color.g \
        + finite.color.b

    near = range_cone(_range(-math.inf), "sonar_x", 4)
    assert all(math.hypot(p.x, p.y) == pytest.approx(0.2) for p in arc(near))
    assert near.color == finite.color

    none = range_cone(_range(math.nan), "sonar_x", 4)
    assert len(none.points) == 2                            # apex and a short line, no arc
    assert all(p.y == 0.0 and 0.0 <= p.x < 0.2 for p in none.points)
    assert none.points[1].x > 0.0

    infrared = range_cone(_range(1.25, messages.Range.INFRARED), "ir_x", 5)
    assert (infrared.color.r, infrared.color.g, infrared.color.b) != (
        finite.color.r, finite.color.g, finite.color.b)


def test_the_layouts_3d_panel_shows_the_cones_rangers_and_robot_cameras_frustums():
    from pathlib import Path

    from percept import config as config_mod
    from percept.foxglove_bridge import device_streams

    path = Path(__file__).resolve().parents[2] / "foxglove" / "percept_layout.json"
    topics = json.loads(path.read_text())["configById"]["3D!percept"]["topics"]
    rangers = {s.topic for s in device_streams(config_mod.load_default())
               if s.msgtype == messages.RANGE}
    assert rangers
    for topic in (RANGE_CONES_TOPIC, *rangers, "/camera_left/camera_info",
                  "/camera_right/camera_info"):
        assert topics[topic]["visible"] is True, topic   # CameraInfo is off by default


def test_a_fixed_camera_hangs_in_the_room_pitched_and_the_robots_cameras_ride_base_link():
    import numpy as np

    from percept.config import load_default
    from percept.foxglove_bridge import TF_MESSAGE, mount_transforms

    tf = messages.deserialize(mount_transforms(load_default(), 1), TF_MESSAGE)
    by_child = {t.child_frame_id: t for t in tf.transforms}

    def axis(t, v):
        q = t.transform.rotation
        x, y, z, w = q.x, q.y, q.z, q.w
        r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        return r @ np.array(v, float)

    wall = by_child["camera_security"]          # mount [0.2, 0.3, 30 deg], 2.2 m, pitch 25 deg
    assert wall.header.frame_id == "map"
    assert (wall.transform.translation.x, wall.transform.translation.y,
            wall.transform.translation.z) == pytest.approx((0.2, 0.3, 2.2))
    yaw, pitch = math.radians(30.0), math.radians(25.0)
    looking = [math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)]
    assert axis(wall, [0, 0, 1]) == pytest.approx(looking, abs=1e-9)       # optical z: ahead
    assert axis(wall, [0, 1, 0])[2] < 0                                     # optical y: down
    left = by_child["camera_left"]
    assert left.header.frame_id == "base_link" and left.transform.translation.z == \
        pytest.approx(0.35)
    assert axis(left, [0, 0, 1]) == pytest.approx([1, 0, 0], abs=1e-9)
