"""A process's ROS 2 node on an rmw_zenoh graph: its node token and its topics' publishers.

One :class:`Ros2Node` per process that publishes (the daemon, each worker), holding its
``NN`` token while it lives. :meth:`Ros2Node.publisher` makes a :class:`Ros2Publisher` for a
topic: a Zenoh publisher on rmw_zenoh's data key and the topic's ``MP`` token (held while
:meth:`Ros2Publisher.set_alive` says so: a device's topics while it streams), with the GID
rmw_zenoh derives from that token in every attachment (:mod:`bus.ros2` has the formats and
their sources).

The QoS a topic declares is what its Zenoh publisher really does (our decision): Zenoh's
reliable transport with congestion control DROP is what rmw_zenoh does for a RELIABLE,
KEEP_LAST publisher; nothing is kept for late joiners (VOLATILE); depth 1 (nothing is queued
for a subscriber beyond the sample in flight). A mirror publisher puts nothing while no
subscriber matches its key (a matching listener says when one does), so an image costs no
second copy until a ROS tool subscribes; the sequence number is the stream's own, so a ROS
subscriber sees it rise by one per message from the first it gets.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
from typing import Any

import zenoh

from bus import attachment, messages, ros2
from bus.ros2 import QoS, Ros2Config

__all__ = ["REPLAY_QOS", "STREAM_QOS", "Ros2Node", "Ros2Publisher"]

STREAM_QOS = QoS(ros2.RELIABLE, ros2.VOLATILE, ros2.KEEP_LAST, 1)
# a replay waits for a slow subscriber rather than drop (percept play): KEEP_ALL, which
# rmw_zenoh, like us, publishes with congestion control BLOCK
REPLAY_QOS = QoS(ros2.RELIABLE, ros2.VOLATILE, ros2.KEEP_ALL, ros2.DEFAULT_DEPTH)


class Ros2Publisher:
    """One topic of a node: the data key's publisher, the ``MP`` token and its GID."""

    def __init__(self, node: Ros2Node, entity_id: int, topic: str, msgtype: str,
                 qos: QoS = STREAM_QOS, priority: zenoh.Priority = zenoh.Priority.DATA_HIGH,
                 express: bool = True) -> None:
        cfg = node.config
        self.node = node
        self.topic = topic
        self.msgtype = msgtype
        self.type_hash = messages.type_hash(msgtype)
        self.key = ros2.data_key(cfg.domain_id, topic, msgtype, self.type_hash)
        self.token_key = ros2.entity_token(ros2.PUBLISHER, cfg.domain_id, node.zid,
                                           node.node_id, entity_id, cfg.namespace, node.name,
                                           topic, msgtype, self.type_hash, qos)
        self.gid = ros2.gid_of(self.token_key)
        self.failures = 0
        self._token: Any = None
        self._lock = threading.Lock()
        # as rmw_zenoh maps QoS (rmw_publisher_data.cpp): BLOCK only for RELIABLE + KEEP_ALL
        blocking = qos.reliability == ros2.RELIABLE and qos.history == ros2.KEEP_ALL
        self._publisher = node.session.declare_publisher(
            self.key, encoding=messages.encoding(msgtype),
            congestion_control=(zenoh.CongestionControl.BLOCK if blocking
                                else zenoh.CongestionControl.DROP),
            priority=priority, express=express)
        self.matching = False
        self._listener = self._publisher.declare_matching_listener(self._on_matching)
        self.matching = self._publisher.matching_status.matching

    def _on_matching(self, status: Any) -> None:
        self.matching = bool(status.matching)

    @property
    def alive(self) -> bool:
        return self._token is not None

    def set_alive(self, alive: bool) -> None:
        """Declare (True) or undeclare the topic's ``MP`` token."""
        with self._lock:
            if alive and self._token is None:
                self._token = self.node.session.liveliness().declare_token(self.token_key)
            elif not alive and self._token is not None:
                token, self._token = self._token, None
                with contextlib.suppress(zenoh.ZError):
                    token.undeclare()

    def put(self, payload: bytes, seq: int, stamp_wall_ns: int) -> None:
        """Put one CDR payload with the attachment (``seq``, stamp, this topic's GID); nothing
        while no subscriber matches."""
        if not self.matching:
            return
        try:
            self._publisher.put(payload, attachment=attachment.encode(seq, stamp_wall_ns,
                                                                      self.gid))
        except zenoh.ZError:
            self.failures += 1

    def close(self) -> None:
        self.set_alive(False)
        with contextlib.suppress(zenoh.ZError):
            self._listener.undeclare()
        with contextlib.suppress(zenoh.ZError):
            self._publisher.undeclare()


class Ros2Node:
    """A node (``name`` in the config's namespace) of the process's session: its ``NN``
    token from construction to :meth:`close`. Ids as rmw_zenoh numbers them: one counter per
    process from 0 (the node takes the first it is given)."""

    _ids = itertools.count()
    _ids_lock = threading.Lock()

    def __init__(self, session: zenoh.Session, config: Ros2Config, name: str) -> None:
        self.session = session
        self.config = config
        self.name = name
        self.zid = str(session.zid())
        self.node_id = self.next_id()
        self.token_key = ros2.node_token(config.domain_id, self.zid, self.node_id,
                                         config.namespace, name)
        self.gid = ros2.gid_of(self.token_key)
        self._token = session.liveliness().declare_token(self.token_key)
        self.publishers: list[Ros2Publisher] = []

    @classmethod
    def next_id(cls) -> int:
        with cls._ids_lock:
            return next(cls._ids)

    def publisher(self, topic: str, msgtype: str, qos: QoS = STREAM_QOS,
                  priority: zenoh.Priority = zenoh.Priority.DATA_HIGH,
                  express: bool = True) -> Ros2Publisher:
        publisher = Ros2Publisher(self, self.next_id(), topic, msgtype, qos, priority, express)
        self.publishers.append(publisher)
        return publisher

    def close(self) -> None:
        for publisher in self.publishers:
            publisher.close()
        with contextlib.suppress(zenoh.ZError):
            self._token.undeclare()
