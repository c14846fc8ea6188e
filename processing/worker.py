"""The common loop of every worker: subscribe, queue, compute, publish.

A worker is a Zenoh client of the daemon's router. Samples are queued by the Zenoh callback
(which never blocks) into a bounded queue that drops the oldest sample when full and counts
it; one thread decodes and computes. Outputs go to ``<prefix>/processing/<name>/<stream>``
with the daemon's conventions: CDR, ``application/cdr;<type>`` encoding, the 33-byte
attachment with a per-stream sequence number and the acquisition time of the input the
output was computed from. ``<prefix>/processing/<name>/status`` answers with counters.
Under systemd it sends READY=1, and WATCHDOG=1 while its loop turns.
"""

from __future__ import annotations

import abc
import collections
import logging
import threading
import time
from collections.abc import Sequence
from typing import Any, Protocol

import zenoh

from bus import attachment, messages
from bus.config import BusConfig
from bus.ros2 import input_key, topic_of_key
from bus.ros2_node import Ros2Node
from bus.schema import Key
from bus.sdnotify import Notifier
from bus.session import JsonQueryable, StreamPublisher, open_session
from processing.config import WorkerConfig

log = logging.getLogger("percept.worker")


class RobotView(Protocol):
    """What a worker reads of the config (an :class:`acquisition.config.Config` is one): the
    bus, and the devices (``name``, ``kind``, ``mount`` [x m, y m, yaw deg])."""

    @property
    def bus(self) -> BusConfig: ...
    @property
    def devices(self) -> Sequence[Any]: ...
    def device(self, name: str) -> Any: ...


class Worker(abc.ABC):
    """The contract of a worker kind, and the loop every worker shares.

    A kind sets ``kind`` (its registry name), ``keys`` (its declared ``[[worker]]`` keys,
    :mod:`processing.worker_schema`), ``default_inputs`` (key expressions with
    ``{prefix}``), and implements :meth:`handle`; it may extend :meth:`status` (counters of
    its own) and :meth:`inputs`. Nothing else is looked for."""

    kind = ""
    keys: tuple[Key, ...] = ()
    default_inputs: tuple[str, ...] = ()   # with "{prefix}" substituted

    def __init__(self, config: RobotView, spec: WorkerConfig) -> None:
        self.config = config
        self.spec = spec
        self.params = dict(spec.params)
        self.prefix = config.bus.prefix
        self.base_key = f"{self.prefix}/processing/{spec.name}"
        self.session: Any = None
        self.ros2: Ros2Node | None = None   # [ros2] enabled: node <node>_<worker>
        self.publishers: dict[str, StreamPublisher] = {}
        self.counters = {"received": 0, "processed": 0, "dropped": 0, "undecodable": 0,
                         "errors": 0, "published": 0}
        self.last_error = ""
        self.verdicts: dict[str, int] = {}
        self._verdict_lock = threading.Lock()   # the status queryable reads from its thread

    def tally(self, verdict: str) -> None:
        """Count one outcome (e.g. a filter's rejection reason), shown in the status."""
        with self._verdict_lock:
            self.verdicts[verdict] = self.verdicts.get(verdict, 0) + 1

    # --- for subclasses -----------------------------------------------------------
    def inputs(self) -> tuple[str, ...]:
        chosen = self.spec.inputs or self.default_inputs
        domain = self.config.bus.ros2.domain_id     # "ros2:/topic": its rmw_zenoh key
        return tuple(input_key(k.format(prefix=self.prefix), domain) for k in chosen)

    @abc.abstractmethod
    def handle(self, key: str, msgtype: str, message: Any, stamp_ns: int) -> None:
        """One decoded input ``message`` of ROS type ``msgtype`` from ``key``, acquired at
        ``stamp_ns`` (wall clock): compute, and :meth:`publish` what follows. An input read
        from a ROS 2 topic (``ros2:/sonar_front/range``) comes with its topic as the key,
        without the leading slash (``sonar_front/range``)."""

    def publish(self, stream: str, msgtype: str, message: Any, stamp_ns: int) -> None:
        publisher = self.publishers.get(stream)
        if publisher is None:
            publisher = StreamPublisher(self.session, f"{self.base_key}/{stream}", msgtype)
            if self.ros2 is not None:      # also on /<namespace>/processing/<worker>/<stream>
                publisher.mirror = self.ros2.publisher(
                    self.ros2.config.topic("processing", self.spec.name, stream), msgtype)
                publisher.mirror.set_alive(True)
            self.publishers[stream] = publisher
        publisher.publish(message, stamp_ns)
        self.counters["published"] += 1

    def status(self) -> dict[str, Any]:
        with self._verdict_lock:
            verdicts = dict(self.verdicts)
        return {"name": self.spec.name, "kind": self.kind, "inputs": list(self.inputs()),
                **self.counters, "verdicts": verdicts, "last_error": self.last_error}

    # --- the loop ----------------------------------------------------------------------
    def run(self, stop: threading.Event, duration: float | None = None,
            session: Any = None) -> int:
        notifier = Notifier()
        inbox: collections.deque[Any] = collections.deque(maxlen=self.spec.queue)
        ready = threading.Condition()

        def enqueue(sample: Any) -> None:   # on Zenoh's thread: never block
            with ready:
                if len(inbox) == inbox.maxlen:
                    self.counters["dropped"] += 1
                inbox.append(sample)
                self.counters["received"] += 1
                ready.notify()

        own = session is None
        self.session = session or open_session(self.config.bus, as_tool=True, wait_s=None,
                                               stop=stop)
        ros2 = self.config.bus.ros2
        if ros2.enabled:
            self.ros2 = Ros2Node(self.session, ros2, f"{ros2.node}_{self.spec.name}")
        # on Zenoh's network thread (not one Python thread per subscriber): the inbox then
        # holds the samples of every input in the order the link delivered them, so a worker
        # with two inputs (ranges and poses) interleaves them the same live and on a replay
        handler = zenoh.handlers.Callback(enqueue, indirect=False)
        subscribers = [self.session.declare_subscriber(k, handler) for k in self.inputs()]
        status = JsonQueryable(self.session, f"{self.base_key}/status", self.status)
        notifier.ready(f"{self.spec.name}: subscribed")
        log.info("%s (%s): subscribed to %s", self.spec.name, self.kind,
                 ", ".join(self.inputs()))
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while not stop.is_set():
                if deadline is not None and time.monotonic() > deadline:
                    break
                notifier.watchdog()
                with ready:
                    if not inbox:
                        ready.wait(0.5)
                    sample = inbox.popleft() if inbox else None
                if sample is not None:
                    self._process(sample)
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()
            status.close()
            for publisher in self.publishers.values():
                publisher.close()
            if self.ros2 is not None:
                self.ros2.close()
            if own:
                self.session.close()
        return 0

    def _process(self, sample: Any) -> None:
        key = str(sample.key_expr)
        msgtype = messages.msgtype_of(sample.encoding, key)
        try:
            if msgtype is None:
                raise ValueError(f"not a CDR sample with a known type: {sample.encoding}")
            message = messages.deserialize(sample.payload.to_bytes(), msgtype)
            stamp = (attachment.decode(sample.attachment.to_bytes()).time_ns
                     if sample.attachment is not None else time.time_ns())
        except Exception:  # noqa: BLE001 - untrusted input: count it, skip it
            self.counters["undecodable"] += 1
            return
        topic = topic_of_key(key)    # a ROS 2 input: handled as its topic, "sonar_front/range"
        try:
            self.handle(key if topic is None else topic[1:], msgtype, message, stamp)
            self.counters["processed"] += 1
        except Exception as exc:  # noqa: BLE001 - one bad input must not stop the worker
            self.counters["errors"] += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.exception("%s: while handling %s", self.spec.name, key)
