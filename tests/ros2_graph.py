"""A test-side reader of an rmw_zenoh graph, written from rmw_zenoh's ``docs/design.md``
(sections "Graph Cache" and "Topic and Service name mapping to Zenoh key expressions"), not
from percept's code: what a ROS 2 machine running rmw_zenoh_cpp would make of the bus.

- The graph: every liveliness token under ``@ros2_lv/<domain>/**``, split on ``/`` into
  admin space, domain, zid, node id, entity id, kind (NN, MP, MS, SS, SC), enclave,
  namespace, node name, and for topic entities topic, type, type hash and QoS; ``%`` stands
  for ``/`` in a name.
- A topic's data: the key ``<domain>/<topic without the leading slash>/<type>/<hash>``,
  payloads CDR (decoded with rosbags from the type named in the token), every sample with
  the attachment (int64 sequence number, int64 source timestamp, 16-byte GID with its
  length byte).
"""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field
from typing import Any

from rosbags.typesys import Stores, get_typestore

JAZZY = get_typestore(Stores.ROS2_JAZZY)


@dataclass
class Entity:
    zid: str
    node_id: str
    entity_id: str
    kind: str
    namespace: str
    node: str
    topic: str = ""
    type_name: str = ""     # sensor_msgs::msg::dds_::Range_
    type_hash: str = ""
    qos: str = ""
    key: str = ""

    @property
    def ros_type(self) -> str:
        """``sensor_msgs::msg::dds_::Range_`` -> ``sensor_msgs/msg/Range``."""
        package, interface, _, name = self.type_name.split("::")
        return f"{package}/{interface}/{name.removesuffix('_')}"


def parse(key: str) -> Entity | None:
    parts = key.split("/")
    if parts[0] != "@ros2_lv" or len(parts) not in (9, 13):
        return None

    def name(part: str) -> str:
        return part.replace("%", "/")

    entity = Entity(parts[2], parts[3], parts[4], parts[5], name(parts[7]), parts[8], key=key)
    if len(parts) == 13:
        entity.topic, entity.type_name = name(parts[9]), parts[10]
        entity.type_hash, entity.qos = parts[11], parts[12]
    return entity


def graph(session: Any, domain_id: int = 0, timeout: float = 3.0) -> list[Entity]:
    """Every entity whose token is alive now (a liveliness query, as rmw_zenoh makes at
    start-up)."""
    replies = session.liveliness().get(f"@ros2_lv/{domain_id}/**", timeout=timeout)
    found = [parse(str(r.ok.key_expr)) for r in replies if r.ok is not None]
    return [e for e in found if e is not None]


def data_key(domain_id: int, entity: Entity) -> str:
    return f"{domain_id}/{entity.topic.lstrip('/')}/{entity.type_name}/{entity.type_hash}"


def attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of a 33-byte rmw_zenoh attachment."""
    assert len(data) == 33, f"attachment of {len(data)} bytes"
    seq, stamp, length = struct.unpack_from("<qqB", data)
    assert length == 16
    return seq, stamp, data[17:]


@dataclass
class TopicEcho:
    """``ros2 topic echo`` in a few lines: the decoded samples of one topic."""

    session: Any
    domain_id: int
    entity: Entity
    samples: list[tuple[Any, tuple[int, int, bytes]]] = field(default_factory=list)
    ready: threading.Condition = field(default_factory=threading.Condition)

    def __post_init__(self) -> None:
        self.sub = self.session.declare_subscriber(data_key(self.domain_id, self.entity),
                                                   self._on)

    def _on(self, sample: Any) -> None:
        message = JAZZY.deserialize_cdr(bytes(sample.payload.to_bytes()),
                                        self.entity.ros_type)
        with self.ready:
            self.samples.append((message, attachment(bytes(sample.attachment.to_bytes()))))
            self.ready.notify_all()

    def wait(self, count: int, timeout: float = 15.0) -> list[tuple[Any, tuple[int, int, bytes]]]:
        with self.ready:
            self.ready.wait_for(lambda: len(self.samples) >= count, timeout)
            return list(self.samples)

    def close(self) -> None:
        self.sub.undeclare()
