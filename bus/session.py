"""The Zenoh bus: session, per-stream publishers with sequence numbers, presence, queryables.

Key expressions (``<prefix>`` from ``[bus] prefix``, default ``robot``)::

    <prefix>/<kind>/<name>/<stream>      measurements, e.g. robot/maxbotix/sonar_front/range
    <prefix>/<kind>/<name>/diagnostics   diagnostic_msgs/msg/DiagnosticArray, 1 Hz
    <prefix>/<kind>/<name>               liveliness token, held while the device streams
    <prefix>/daemon/status               queryable: JSON snapshot of every device
    <prefix>/daemon/config               queryable: the effective config as JSON

Measurement and diagnostics payloads are CDR with encoding ``application/cdr;<ROS type>`` and
the 33-byte rmw_zenoh-layout attachment (:mod:`bus.attachment`). Publishers use
congestion control DROP (an acquisition path never blocks on a slow subscriber) with
DATA_HIGH priority and express for small measurements.

Security: by default the session listens on loopback only and multicast scouting is off;
queries arriving over the network are untrusted: their parameters are ignored.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh

from bus import attachment, messages
from bus.config import BusConfig
from bus.errors import BusError, zenoh_error_text

if TYPE_CHECKING:
    from bus.ros2_node import Ros2Publisher


def zenoh_config(bus: BusConfig, as_tool: bool = False) -> zenoh.Config:
    """The Zenoh config for the daemon, or (``as_tool``) for echo/status connecting to it."""
    try:
        conf = zenoh.Config.from_file(bus.zenoh_config) if bus.zenoh_config else zenoh.Config()
        if as_tool:
            # A client of the daemon's router: it listens nowhere, and the router routes
            # between it and every other tool or worker. Once connected, Zenoh reconnects
            # by itself across a daemon restart.
            conf.insert_json5("mode", json.dumps("client"))
            conf.insert_json5("connect/endpoints",
                              json.dumps([*map(_connectable, bus.listen), *bus.connect]))
            conf.insert_json5("listen/endpoints", json.dumps([]))
        else:
            conf.insert_json5("mode", json.dumps(bus.mode))
            conf.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
            conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
    except (zenoh.ZError, ValueError) as exc:
        raise BusError(f"bad Zenoh configuration: {zenoh_error_text(exc)}") from exc
    return conf


def _connectable(endpoint: str) -> str:
    """A listen endpoint as a tool on this machine connects to it (wildcard -> loopback)."""
    return (endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]"))


def open_session(bus: BusConfig, as_tool: bool = False, wait_s: float | None = 0.0,
                 stop: threading.Event | None = None) -> zenoh.Session:
    """Open the daemon's session, or (``as_tool``) a client session to the daemon.

    A client cannot open until it reaches the daemon: it retries with back-off for
    ``wait_s`` seconds (None: until ``stop`` is set), then raises BusError.
    """
    zenoh.init_log_from_env_or("error")
    deadline = None if wait_s is None else time.monotonic() + wait_s
    delay = 0.05
    stop = stop or threading.Event()
    while True:
        try:
            return zenoh.open(zenoh_config(bus, as_tool))
        except zenoh.ZError as exc:
            error = exc
        if not as_tool or (deadline is not None and time.monotonic() + delay > deadline):
            raise BusError(f"cannot open the Zenoh session: {zenoh_error_text(error)}")
        if stop.wait(delay):
            raise BusError("stopped while waiting for the daemon")
        delay = min(delay * 2, 1.0)


class StreamPublisher:
    """Publishes one stream's messages with a sequence number from 1 and the attachment;
    with a ``mirror`` (:class:`bus.ros2_node.Ros2Publisher`), each also on its ROS 2 topic,
    with the same sequence number and stamp.

    ``congestion_control`` is DROP for acquisition (a slow subscriber never holds a device
    back; an express sample that finds the link's queue full is dropped after Zenoh's 1 ms
    wait); BLOCK for a sender that must lose nothing, such as a test's burst."""

    def __init__(self, session: zenoh.Session, key: str, msgtype: str,
                 priority: zenoh.Priority = zenoh.Priority.DATA_HIGH,
                 express: bool = True,
                 congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.DROP,
                 ) -> None:
        self.key = key
        self.msgtype = msgtype
        self.gid = attachment.gid_for(key)
        self.seq = 0
        self.failures = 0
        self.mirror: Ros2Publisher | None = None
        self._publisher = session.declare_publisher(
            key, encoding=messages.encoding(msgtype),
            congestion_control=congestion_control, priority=priority, express=express)

    def publish(self, message: Any, stamp_wall_ns: int) -> int:
        """Serialise and put one message (``bytes``: already CDR, see :mod:`bus.fast_cdr`);
        returns its sequence number."""
        payload = message if isinstance(message, bytes) else messages.serialize(message,
                                                                                 self.msgtype)
        self.seq += 1
        try:
            self._publisher.put(payload,
                                attachment=attachment.encode(self.seq, stamp_wall_ns, self.gid))
        except zenoh.ZError:
            self.failures += 1
        if self.mirror is not None:
            self.mirror.put(payload, self.seq, stamp_wall_ns)
        return self.seq

    def close(self) -> None:
        if self.mirror is not None:
            self.mirror.close()
        with contextlib.suppress(zenoh.ZError):
            self._publisher.undeclare()


class JsonQueryable:
    """Answers ``get`` on ``key`` with ``handler()`` as JSON, from its own thread.

    Zenoh callbacks must not block or call Zenoh, so the callback only queues the query.
    """

    def __init__(self, session: zenoh.Session, key: str, handler: Callable[[], Any]) -> None:
        self.key = key
        self.handler = handler
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=64)
        self._queryable = session.declare_queryable(key, self._enqueue)
        self._thread = threading.Thread(target=self._serve, name=f"query-{key}", daemon=True)
        self._thread.start()

    def _enqueue(self, query: Any) -> None:
        try:
            self._queue.put_nowait(query)
        except queue.Full:
            query.drop()  # a flood of queries is not our problem to buffer

    def _serve(self) -> None:
        while True:
            query = self._queue.get()
            if query is None:
                return
            try:
                body = json.dumps(self.handler(), default=str)
                query.reply(self.key, body, encoding=zenoh.Encoding.APPLICATION_JSON)
            except Exception as exc:  # never let one bad reply kill the thread
                with contextlib.suppress(zenoh.ZError):
                    query.reply_err(json.dumps({"error": str(exc)}))
            finally:
                query.drop()

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._queryable.undeclare()
        self._queue.put(None)
        self._thread.join(timeout=2.0)


class Presence:
    """A liveliness token that can be raised and dropped repeatedly."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.session = session
        self.key = key
        self._token: Any = None
        self._lock = threading.Lock()

    @property
    def alive(self) -> bool:
        return self._token is not None

    def set(self, alive: bool) -> None:
        with self._lock:
            if alive and self._token is None:
                self._token = self.session.liveliness().declare_token(self.key)
            elif not alive and self._token is not None:
                token, self._token = self._token, None
                with contextlib.suppress(zenoh.ZError):
                    token.undeclare()
