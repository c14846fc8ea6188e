"""The daemon's bus as a Foxglove WebSocket server (``percept view``), with foxglove-sdk.

Every stream is a channel on its ROS 2 topic (:meth:`bus.ros2.Ros2Config.topic`:
``/sonar_front/range``; every device's diagnostics together on ``/diagnostics``; workers'
on ``/processing/<worker>/<stream>``, the simulation's on ``/sim/...``), schema encoding
``ros2msg`` (the .msg text with its dependencies, as rosbag2 writes it), message encoding
``cdr``: the daemon's CDR bytes go out unchanged, stamped with the sample's acquisition
time (its attachment). Extra channels: ``/tf_static`` (``base_link`` -> each device's
``frame_id`` from its ``mount``, ``map`` -> ``odom`` identity), in simulation ``/tf``
(``odom`` -> ``base_link`` from ``<prefix>/sim/ground_truth/odom``), and ``/range_cones``
(``visualization_msgs/MarkerArray``: each ranger's field of view as a sector drawn to its
latest ``sensor_msgs/Range``, see :func:`range_cone`), for viewers that draw no Range.

Nothing reaches the viewer's process that no client subscribed to: a device stream's Zenoh
subscriber is declared on a channel's first subscription and undeclared on its last (the
Range streams' also while a client subscribes to ``/range_cones``).
Workers' and the simulation's streams are found by a discovery subscriber on
``<prefix>/processing/**`` and ``<prefix>/sim/**`` (their streams are not in the config).

A Zenoh callback never blocks: it copies the payload into :class:`DropOldest` (bounded in
items and bytes, the oldest dropped and counted) and returns; one pump thread logs to the
SDK, whose per-client queue (``backlog`` messages) also drops its oldest. Images go to each
client on its own, at most ``image_hz`` per channel (the rest counted per client as
throttled), so a viewer never slows acquisition and one slow viewer not another.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np
import zenoh

from bus import attachment, messages
from bus.errors import BusLayerError
from percept.bag.topics import key_chunks, ros_topic

log = logging.getLogger("percept.view")

__all__ = ["BODY_FRAME", "RANGE_CONES_TOPIC", "DropOldest", "FoxgloveBridge", "Stream",
           "ViewError", "device_streams", "msgdef", "mount_transforms", "range_cone",
           "stream_topic"]

BODY_FRAME, ODOM_FRAME, MAP_FRAME = "base_link", "odom", "map"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC_TOPIC, TF_TOPIC = "/tf_static", "/tf"
IMAGE_TYPES = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"})
# LaserScan's +x is the scanner's 0 deg ray, at its right: the mount's yaw is its 90 deg ray
SCAN_FRAME_YAW_DEG = -90.0
CAMERA_KINDS = frozenset({"framegrabber"})
RANGE_CONES_TOPIC = "/range_cones"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
CONE_ARC_SEGMENTS = 16            # straight pieces of a cone's arc
CONE_LIFETIME_NS = 500_000_000    # a cone no newer Range replaced vanishes after 0.5 s
CONE_LINE_WIDTH_M = 0.01
CONE_NAN_LINE_M = 0.05            # NaN (no reading): a short line along the beam, no arc
# (r, g, b, a) by Range.radiation_type (0 ULTRASOUND, 1 INFRARED); the dim one for +inf
CONE_COLOURS = {0: (0.15, 0.65, 1.0, 0.9), 1: (1.0, 0.3, 0.15, 0.9)}
CONE_OTHER_COLOUR = (0.8, 0.8, 0.8, 0.9)
CONE_DIM = 0.3                    # +inf (nothing within max_range): colour and alpha x0.3


class ViewError(BusLayerError):
    """``percept view`` could not serve (the WebSocket port, the bus)."""


@dataclass(frozen=True)
class Stream:
    """One channel: the Zenoh key expression it comes from, its ROS topic and type."""

    keyexpr: str
    topic: str
    msgtype: str
    discovered: bool = False      # arrives through the discovery subscriber

    @property
    def image(self) -> bool:
        return self.msgtype in IMAGE_TYPES


@cache
def msgdef(msgtype: str) -> str:
    """The ``ros2msg`` schema text: the type's .msg definition, then each type it uses
    after a line of 80 ``=`` and ``MSG: <pkg>/<Type>`` (rosbags' ``generate_msgdef``)."""
    text, _ = messages.TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return text


def stream_topic(key: str, prefix: str, ros2: Any) -> str | None:
    """The ROS topic of a percept key, as the ``[ros2]`` mapping names it (device streams
    ``/<ns>/<device>/<stream>``, diagnostics ``/diagnostics``, workers
    ``/<ns>/processing/<worker>/<stream>``: :func:`percept.bag.topics.ros_topic`), and
    simulation keys as ``/<ns>/sim/...``. None for a key outside ``prefix`` or one that is no
    stream (queryables, tokens)."""
    rest = key_chunks(key, prefix)
    if rest is not None and rest[0] == "sim" and len(rest) >= 3:
        return ros2.topic(*rest)
    return ros_topic(key, prefix, ros2)


def device_streams(config: Any) -> list[Stream]:
    """The config's device streams and ``/diagnostics``, in config order."""
    from acquisition.registry import get_kind
    from bus.ros2 import DIAGNOSTICS_TOPIC

    prefix, ros2 = config.bus.prefix, config.bus.ros2
    streams = []
    for device in config.devices:
        for stream, msgtype in get_kind(device.kind).streams(device).items():
            streams.append(Stream(f"{prefix}/{device.kind}/{device.name}/{stream}",
                                  ros2.topic(device.name, stream), msgtype))
    if config.devices:
        streams.append(Stream(f"{prefix}/*/*/diagnostics", DIAGNOSTICS_TOPIC,
                              messages.DIAGNOSTIC_ARRAY))
    return streams


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation roll, pitch, yaw [rad] (ROS's fixed-axis XYZ)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _qmul(a: tuple[float, float, float, float], b: tuple[float, float, float, float]
          ) -> tuple[float, float, float, float]:
    """The rotation ``a`` after ``b`` (quaternions as (x, y, z, w))."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def _transform(stamp_ns: int, parent: str, child: str, x: float, y: float,
               q: tuple[float, float, float, float], z: float = 0.0) -> Any:
    t = messages.TYPESTORE.types
    return t["geometry_msgs/msg/TransformStamped"](
        header=messages.header(stamp_ns, parent), child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


def mount_transforms(config: Any, stamp_ns: int) -> bytes:
    """``/tf_static`` as CDR: ``map`` -> ``odom`` identity, and ``base_link`` -> each
    device's ``frame_id`` at its ``mount`` [x m, y m, yaw deg]. A laser scanner's frame is
    turned by -90 deg (its +x is its 0 deg ray, the mount's yaw its 90 deg ray); a camera's
    is its optical frame (z forward, x right, y down), at its ``camera_height_m`` and
    pitched down by its ``pitch_deg``; a camera with ``fixed_mount`` hangs in the room, so
    its parent is ``map`` (its mount is a pose in the room), not ``base_link``."""
    transforms = [_transform(stamp_ns, MAP_FRAME, ODOM_FRAME, 0.0, 0.0, (0.0, 0.0, 0.0, 1.0))]
    seen = set()
    for device in config.devices:
        if device.frame_id in seen or device.frame_id == BODY_FRAME:
            continue
        seen.add(device.frame_id)
        x, y, yaw_deg = device.mount
        yaw = math.radians(yaw_deg)
        if device.kind.startswith("sick"):
            q = _quaternion(0.0, 0.0, yaw + math.radians(SCAN_FRAME_YAW_DEG))
        elif device.kind in CAMERA_KINDS:
            params = device.params
            pitch = math.radians(float(params.get("pitch_deg", 0.0)))
            optical = _quaternion(-math.pi / 2, 0.0, -math.pi / 2)
            q = _qmul(_quaternion(0.0, pitch, yaw), optical)
            parent = MAP_FRAME if params.get("fixed_mount") else BODY_FRAME
            transforms.append(_transform(stamp_ns, parent, device.frame_id, x, y, q,
                                         float(params.get("camera_height_m", 0.0))))
            continue
        else:
            q = _quaternion(0.0, 0.0, yaw)
        transforms.append(_transform(stamp_ns, BODY_FRAME, device.frame_id, x, y, q))
    return messages.serialize(messages.TYPESTORE.types[TF_MESSAGE](transforms=transforms),
                              TF_MESSAGE)


def range_cone(message: Any, ns: str, marker_id: int) -> Any:
    """The ``visualization_msgs/Marker`` of one ``sensor_msgs/Range``: a LINE_STRIP in the
    ranger's frame (``message.header.frame_id``, its stamp) from the apex at the origin along
    the ray at -field_of_view/2 about +x, the arc at the range across the field of view, and
    back to the apex. As REP 117 reads the range: +inf (nothing within max_range) draws the
    arc at max_range in a dim colour, -inf (closer than min_range) at min_range, NaN (no
    reading) no arc, only a short line along +x. Coloured by radiation type (ultrasound blue,
    infrared red); ``ns`` and ``marker_id`` fixed per device so that each replaces the last;
    ``lifetime`` 0.5 s, ``frame_locked``."""
    t = messages.TYPESTORE.types
    marker_type = t["visualization_msgs/msg/Marker"]
    point = t["geometry_msgs/msg/Point"]
    r, g, b, a = CONE_COLOURS.get(message.radiation_type, CONE_OTHER_COLOUR)
    value = float(message.range)
    if math.isnan(value):
        points = [point(x=0.0, y=0.0, z=0.0), point(x=CONE_NAN_LINE_M, y=0.0, z=0.0)]
    else:
        if value == math.inf:
            value = float(message.max_range)
            r, g, b, a = r * CONE_DIM, g * CONE_DIM, b * CONE_DIM, a * CONE_DIM
        elif value == -math.inf:
            value = float(message.min_range)
        half = float(message.field_of_view) / 2
        arc = [-half + 2 * half * i / CONE_ARC_SEGMENTS for i in range(CONE_ARC_SEGMENTS + 1)]
        points = [point(x=0.0, y=0.0, z=0.0),
                  *(point(x=value * math.cos(angle), y=value * math.sin(angle), z=0.0)
                    for angle in arc),
                  point(x=0.0, y=0.0, z=0.0)]
    sec, nanosec = divmod(CONE_LIFETIME_NS, 1_000_000_000)
    return marker_type(
        header=messages.Header(stamp=message.header.stamp, frame_id=message.header.frame_id),
        ns=ns, id=marker_id, type=marker_type.LINE_STRIP, action=marker_type.ADD,
        pose=t["geometry_msgs/msg/Pose"](
            position=point(x=0.0, y=0.0, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=t["geometry_msgs/msg/Vector3"](x=CONE_LINE_WIDTH_M, y=0.0, z=0.0),
        color=t["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a),
        lifetime=t["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nanosec),
        frame_locked=True, points=points, colors=[],
        texture_resource="", texture=t["sensor_msgs/msg/CompressedImage"](
            header=messages.Header(stamp=messages.Time(sec=0, nanosec=0), frame_id=""),
            format="", data=np.zeros(0, dtype=np.uint8)),
        uv_coordinates=[], text="", mesh_resource="",
        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="",
                                                        data=np.zeros(0, dtype=np.uint8)),
        mesh_use_embedded_materials=False)


def range_cones(payload: bytes, ns: str, marker_id: int) -> bytes:
    """``/range_cones`` as CDR: a MarkerArray of the one cone of a Range's CDR bytes."""
    marker = range_cone(messages.deserialize(payload, messages.RANGE), ns, marker_id)
    return messages.serialize(messages.TYPESTORE.types[MARKER_ARRAY](markers=[marker]),
                              MARKER_ARRAY)


def odom_transform(payload: bytes) -> bytes:
    """``/tf`` as CDR from a ground-truth ``nav_msgs/Odometry``: ``odom`` -> its child."""
    odom = messages.deserialize(payload, messages.ODOMETRY)
    t = messages.TYPESTORE.types
    pose = odom.pose.pose
    stamped = t["geometry_msgs/msg/TransformStamped"](
        header=messages.Header(stamp=odom.header.stamp, frame_id=ODOM_FRAME),
        child_frame_id=odom.child_frame_id or BODY_FRAME,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=pose.position.x, y=pose.position.y,
                                                       z=pose.position.z),
            rotation=pose.orientation))
    return messages.serialize(t[TF_MESSAGE](transforms=[stamped]), TF_MESSAGE)


@dataclass
class Item:
    """One sample on its way to the pump."""

    key: str
    payload: bytes
    stamp_ns: int
    stream: Stream | None = None
    encoding: str = ""


class DropOldest:
    """A queue whose ``put`` never waits: past ``max_items`` or ``max_bytes`` the oldest
    items go, counted in ``dropped``."""

    def __init__(self, max_items: int, max_bytes: int) -> None:
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.items: deque[Item] = deque()
        self.bytes = 0
        self.dropped = 0
        self.put_count = 0
        self._lock = threading.Lock()
        self.ready = threading.Event()

    def put(self, item: Item) -> None:
        with self._lock:
            self.items.append(item)
            self.bytes += len(item.payload)
            self.put_count += 1
            while len(self.items) > self.max_items or (self.bytes > self.max_bytes
                                                       and len(self.items) > 1):
                old = self.items.popleft()
                self.bytes -= len(old.payload)
                self.dropped += 1
        self.ready.set()

    def take_all(self) -> list[Item]:
        with self._lock:
            items = list(self.items)
            self.items.clear()
            self.bytes = 0
            self.ready.clear()
        return items


@dataclass
class ClientState:
    """What the bridge knows of one connected client (SDK client id = its sink id)."""

    id: int
    channels: set[int] = field(default_factory=set)
    last_image_ns: dict[int, int] = field(default_factory=dict)
    images_sent: int = 0
    images_throttled: int = 0


class FoxgloveBridge:
    """Serves the bus on ``ws://host:port`` (port 0: any free one; see :attr:`port`).

    ``image_hz``: most images a client gets per image channel [1/s]; ``backlog``: the SDK's
    per-client queue [messages]; ``queue_items``/``queue_bytes``: the Zenoh-to-pump queue."""

    def __init__(self, config: Any, session: zenoh.Session, host: str = "127.0.0.1",
                 port: int = 8765, image_hz: float = 10.0, backlog: int = 64,
                 queue_items: int = 512, queue_bytes: int = 32 << 20,
                 simulated: bool | None = None,
                 clock_ns: Callable[[], int] = time.time_ns) -> None:
        self.config = config
        self.session = session
        self.host = host
        self.requested_port = port
        self.image_period_ns = 0 if image_hz <= 0 else round(1e9 / image_hz)
        self.backlog = backlog
        self.queue = DropOldest(queue_items, queue_bytes)
        self.simulated = (any(d.twin for d in config.devices) if simulated is None
                          else simulated)
        self.clock_ns = clock_ns
        self.prefix = config.bus.prefix
        self.ground_truth_key = f"{self.prefix}/sim/ground_truth/odom"
        self.ros2 = config.bus.ros2
        self.streams: dict[str, Stream] = {}          # topic -> stream
        self.channels: dict[str, Any] = {}            # topic -> foxglove.Channel
        self.topic_of_channel: dict[int, str] = {}
        self.clients: dict[int, ClientState] = {}
        self.subscribed_topics: set[str] = set()      # read by Zenoh callbacks, no lock
        self.discovered_keys: dict[str, str | None] = {}   # key -> topic (None: no stream)
        self.logged = 0
        self.undecodable = 0
        self._subscribers: dict[str, Any] = {}        # topic -> zenoh subscriber
        self.ranger_topics: dict[str, int] = {}       # Range device topic -> its cone's id
        self._discovery: list[Any] = []
        self._commands: deque[Callable[[], None]] = deque()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.context: Any = None
        self.server: Any = None

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        """Start the WebSocket server, advertise the config's channels, start the pump.
        Raises ViewError when the port cannot be bound."""
        import foxglove

        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(
                name=f"percept {self.prefix}", host=self.host, port=self.requested_port,
                context=self.context, server_listener=self,
                message_backlog_size=self.backlog)
        except Exception as exc:  # the SDK raises a plain RuntimeError
            raise ViewError(f"cannot serve on {self.host}:{self.requested_port}: {exc}") \
                from exc
        for stream in device_streams(self.config):
            self._advertise(stream)
            if stream.msgtype == messages.RANGE:
                self.ranger_topics[stream.topic] = len(self.ranger_topics)
        if self.ranger_topics:
            self._advertise(Stream("", RANGE_CONES_TOPIC, MARKER_ARRAY))
        self._advertise(Stream("", TF_STATIC_TOPIC, TF_MESSAGE))
        if self.simulated:
            self._advertise(Stream("", TF_TOPIC, TF_MESSAGE))
        for keyexpr in (f"{self.prefix}/processing/**", f"{self.prefix}/sim/**"):
            self._discovery.append(self.session.declare_subscriber(keyexpr, self._on_discovery))
        self._thread = threading.Thread(target=self._pump, name="foxglove-pump", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.server.port)

    def close(self) -> None:
        self._stop.set()
        self.queue.ready.set()
        if self._thread is not None:
            self._thread.join(5.0)
        for subscriber in [*self._discovery, *self._subscribers.values()]:
            with contextlib.suppress(zenoh.ZError):
                subscriber.undeclare()
        self._discovery.clear()
        self._subscribers.clear()
        if self.server is not None:
            self.server.stop()
            self.server = None

    def stats(self) -> dict[str, Any]:
        """Counters: samples queued, dropped by the queue, logged; per client images sent
        and throttled."""
        with self._lock:
            clients = {c.id: {"channels": sorted(self.topic_of_channel.get(i, "?")
                                                 for i in c.channels),
                              "images_sent": c.images_sent,
                              "images_throttled": c.images_throttled}
                       for c in self.clients.values()}
        return {"queued": self.queue.put_count, "dropped": self.queue.dropped,
                "logged": self.logged, "undecodable": self.undecodable,
                "channels": len(self.channels), "clients": clients}

    # --- channels -------------------------------------------------------------------
    def _advertise(self, stream: Stream) -> None:
        import foxglove

        with self._lock:
            if stream.topic in self.channels:
                return
            schema = foxglove.Schema(name=stream.msgtype, encoding="ros2msg",
                                     data=msgdef(stream.msgtype).encode())
            channel = foxglove.Channel(stream.topic, schema=schema, message_encoding="cdr",
                                       context=self.context)
            self.streams[stream.topic] = stream
            self.channels[stream.topic] = channel
            self.topic_of_channel[channel.id()] = stream.topic

    # --- the SDK's listener (its threads: keep short, never call back into the SDK) ----
    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            state = self.clients.setdefault(client.id, ClientState(client.id))
            state.channels.add(channel.id)
            topic = self.topic_of_channel.get(channel.id)
            if topic is None:
                return
            first = topic not in self.subscribed_topics
            self.subscribed_topics.add(topic)
        if topic == TF_STATIC_TOPIC:
            client_id = client.id
            self._command(lambda: self._send_tf_static(client_id))
        elif first:
            self._command(lambda: self._follow(topic))
        self.queue.ready.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            state = self.clients.get(client.id)
            if state is not None:
                state.channels.discard(channel.id)
                state.last_image_ns.pop(channel.id, None)
            topic = self.topic_of_channel.get(channel.id)
            if topic is None:
                return
            if state is not None and not state.channels:
                del self.clients[client.id]          # also how a disconnect ends
            still = any(channel.id in c.channels for c in self.clients.values())
            if not still:
                self.subscribed_topics.discard(topic)
                self._command(lambda: self._unfollow(topic))
        self.queue.ready.set()

    def _command(self, command: Callable[[], None]) -> None:
        self._commands.append(command)
        self.queue.ready.set()

    def _sources(self, topic: str) -> list[str]:
        """The device streams a channel needs: ``/range_cones`` every Range stream's."""
        return list(self.ranger_topics) if topic == RANGE_CONES_TOPIC else [topic]

    def _wanted(self, topic: str) -> bool:
        """Whether a device stream must be fetched: a client subscribes to it, or (a Range
        stream) to ``/range_cones``."""
        return topic in self.subscribed_topics or (
            topic in self.ranger_topics and RANGE_CONES_TOPIC in self.subscribed_topics)

    def _follow(self, topic: str) -> None:
        """Declare the Zenoh subscribers of the device streams a channel needs (its first
        subscription)."""
        for source in self._sources(topic):
            stream = self.streams.get(source)
            if stream is None or not stream.keyexpr or stream.discovered:
                continue
            if not self._wanted(source) or source in self._subscribers:
                continue
            self._subscribers[source] = self.session.declare_subscriber(
                stream.keyexpr, lambda sample, s=stream: self._on_sample(sample, s))

    def _unfollow(self, topic: str) -> None:
        """Undeclare those no channel needs any longer (a channel's last unsubscription)."""
        for source in self._sources(topic):
            if self._wanted(source):
                continue
            subscriber = self._subscribers.pop(source, None)
            if subscriber is not None:
                subscriber.undeclare()

    # --- Zenoh callbacks (never block: copy, queue, return) -----------------------------
    def _on_sample(self, sample: zenoh.Sample, stream: Stream) -> None:
        self.queue.put(Item(str(sample.key_expr), sample.payload.to_bytes(),
                            _stamp(sample), stream))

    def _on_discovery(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        topic = self.discovered_keys.get(key, "")
        if topic == "":                              # first sample of this key: the pump
            self.queue.put(Item(key, sample.payload.to_bytes(), _stamp(sample), None,
                                str(sample.encoding)))
            return
        ground_truth = key == self.ground_truth_key
        if topic is None or not (topic in self.subscribed_topics
                                 or (ground_truth and TF_TOPIC in self.subscribed_topics)):
            return                                   # nobody looks: not even copied
        self.queue.put(Item(key, sample.payload.to_bytes(), _stamp(sample),
                            self.streams.get(topic)))

    # --- the pump -------------------------------------------------------------------
    def _pump(self) -> None:
        while not self._stop.is_set():
            self.queue.ready.wait(0.5)
            while self._commands:
                try:
                    self._commands.popleft()()
                except Exception:  # noqa: BLE001 - one failed subscribe must not stop the pump
                    log.exception("foxglove bridge command")
            for item in self.queue.take_all():
                if self._stop.is_set():
                    return
                try:
                    self._deliver(item)
                except Exception:  # noqa: BLE001 - untrusted payloads, SDK errors
                    self.undecodable += 1
                    log.debug("cannot forward %s", item.key, exc_info=True)

    def _deliver(self, item: Item) -> None:
        stream = item.stream
        if stream is None:
            stream = self._discover(item)
            if stream is None:
                return
        if stream.keyexpr == self.ground_truth_key \
                and TF_TOPIC in self.subscribed_topics:
            self.channels[TF_TOPIC].log(odom_transform(item.payload), log_time=item.stamp_ns)
            self.logged += 1
        if stream.topic in self.ranger_topics and RANGE_CONES_TOPIC in self.subscribed_topics:
            self._deliver_cone(stream, item)
        if stream.topic not in self.subscribed_topics:
            return
        channel = self.channels[stream.topic]
        if stream.image:
            self._deliver_image(channel, item)
        else:
            channel.log(item.payload, log_time=item.stamp_ns)
            self.logged += 1

    def _deliver_cone(self, stream: Stream, item: Item) -> None:
        """``/range_cones`` from one Range sample (``ns`` its device, the key's name); an
        undecodable Range is counted and still forwarded on its own topic."""
        try:
            cones = range_cones(item.payload, stream.keyexpr.split("/")[-2],
                                self.ranger_topics[stream.topic])
        except Exception:  # noqa: BLE001 - untrusted payload
            self.undecodable += 1
            log.debug("no cone from %s", item.key, exc_info=True)
            return
        self.channels[RANGE_CONES_TOPIC].log(cones, log_time=item.stamp_ns)
        self.logged += 1

    def _deliver_image(self, channel: Any, item: Item) -> None:
        """An image to each subscribed client, at most one per ``image_hz`` period each."""
        channel_id = channel.id()
        now = time.monotonic_ns()
        with self._lock:
            due = []
            for state in self.clients.values():
                if channel_id not in state.channels:
                    continue
                last = state.last_image_ns.get(channel_id)
                if last is not None and now - last < self.image_period_ns:
                    state.images_throttled += 1
                    continue
                state.last_image_ns[channel_id] = now
                state.images_sent += 1
                due.append(state.id)
        for client_id in due:
            channel.log(item.payload, log_time=item.stamp_ns, sink_id=client_id)
            self.logged += 1

    def _discover(self, item: Item) -> Stream | None:
        """The first sample of a worker's or the simulation's key: its channel."""
        topic = stream_topic(item.key, self.prefix, self.ros2)
        msgtype = messages.msgtype_of(zenoh.Encoding(item.encoding), item.key) \
            if item.encoding else None
        if topic is None or msgtype is None or (topic in self.streams
                                                and self.streams[topic].keyexpr != item.key):
            self.discovered_keys[item.key] = None
            return None
        stream = Stream(item.key, topic, msgtype, discovered=True)
        self._advertise(stream)
        self.discovered_keys[item.key] = topic
        log.info("channel %s (%s) from %s", topic, msgtype, item.key)
        return stream

    def _send_tf_static(self, client_id: int) -> None:
        self.channels[TF_STATIC_TOPIC].log(mount_transforms(self.config, self.clock_ns()),
                                           log_time=self.clock_ns(), sink_id=client_id)
        self.logged += 1


def _stamp(sample: zenoh.Sample) -> int:
    """The sample's acquisition time [ns since the epoch] from its attachment, else now."""
    if sample.attachment is not None:
        try:
            return attachment.decode(sample.attachment.to_bytes()).time_ns
        except ValueError:
            pass
    return time.time_ns()
