"""What rmw_zenoh (ROS 2 Jazzy) puts on Zenoh, as strings: the ``[ros2]`` table, topic names,
data keys, liveliness tokens, QoS strings and GIDs. No I/O (:mod:`bus.ros2_node` declares
them on a session).

Worked out from ros2/rmw_zenoh's sources (``rmw_zenoh_cpp/src/detail/``; line numbers of
rolling@bfc065f8, the same code in the jazzy 0.2.x releases, ported from zenoh-c to zenoh-cpp)
and ``docs/design.md``:

- **Data key** (``liveliness_utils.cpp`` ``TopicInfo::TopicInfo`` L74-92, ``strip_slashes``
  L59-71): ``<domain_id>/<topic without its leading '/'>/<type>/<RIHS01 hash>``, the topic's
  inner slashes kept, nothing escaped; the type ``<pkg>::msg::dds_::<Name>_``
  (``type_support_common.cpp`` ``_create_type_name`` L42-46). A subscription declares on the
  exact key, so the type and its hash must match byte for byte.
- **Tokens** (``liveliness_utils.cpp`` L98-129 the parts and their order, ``Entity::Entity``
  L395-456, ``mangle_name`` L656-667: every ``/`` becomes ``%``):
  ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/
  <node>[/<topic>/<type>/<hash>/<qos>]``. A node's token repeats its own id
  (``rmw_node_data.cpp`` L40-51); the ids are one counter per process from 0, nodes and
  entities alike (``rmw_context_impl_s.cpp`` L97, L371-375). The enclave and the namespace
  are ``/`` when unset, so ``%``; an empty part would end the token, so none is ever empty.
  The zid is Zenoh's own text of the session id (``str(session.zid())``).
- **QoS string** (``liveliness_utils.cpp`` ``qos_to_keyexpr`` L237-298):
  ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
  <liveliness>,<lease s>,<ns>``, each field empty where it equals rmw_zenoh's default
  (``qos.cpp``: RELIABLE, VOLATILE, KEEP_LAST, depth 42, infinite durations, AUTOMATIC);
  RELIABLE = 1, BEST_EFFORT = 2, TRANSIENT_LOCAL = 1, VOLATILE = 2, KEEP_LAST = 1 (rmw's
  enums). The empty-default form is what Jazzy 0.2.3 and later print (0.2.0-0.2.2 took
  TRANSIENT_LOCAL as the default durability; we target 0.2.4 and later, whose attachment
  layout we use).
- **GID** (``liveliness_utils.cpp`` L446-452): XXH3-128 of the entity's token, its low 64
  bits then its high 64 bits, each little-endian: the 128-bit value little-endian.

Topics (our decision, documented in the README): a device's stream ``/<namespace>/<device>/
<stream>`` (``/sonar_front/range``), a worker's ``/<namespace>/processing/<worker>/<stream>``,
and every device's diagnostics together on ``/diagnostics``. With ``[ros2]`` on, a device or
worker name must be a ROS name token (:func:`name_problem`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import xxhash

from bus import schema
from bus.errors import ConfigError
from bus.schema import Key, SchemaError

__all__ = ["ADMIN_SPACE", "QoS", "ROS2_KEYS", "ROS_INPUT", "Ros2Config", "Token", "data_key",
           "dds_type", "entity_token", "gid_of", "input_key", "mangle", "msgtype_of_key",
           "name_problem", "node_token", "parse_qos", "parse_ros2", "parse_token",
           "topic_name", "topic_of_key", "topic_problem"]

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42               # rmw_zenoh's RMW_ZENOH_DEFAULT_HISTORY_DEPTH
DIAGNOSTICS_TOPIC = "/diagnostics"

_TOKEN_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot be one token of a ROS name (a node name, a topic's part), or None:
    letters, digits and ``_``, not starting with a digit, no ``__`` (reserved by ROS for
    remapping), at most 255 characters (``rmw_validate_node_name``)."""
    if not _TOKEN_RE.match(name) or len(name) > 255:
        return ("is not a valid ROS name: letters, digits and '_', not starting with a digit "
                "(needed with [ros2] enabled: it becomes part of a topic name)")
    if "__" in name:
        return "is not a valid ROS name: '__' is reserved by ROS"
    return None


def _namespace_problem(value: Any) -> str | None:
    if value == "":
        return None
    parts = value.strip("/").split("/") if value.startswith("/") else None
    if not parts or value.endswith("/") or any(name_problem(p) for p in parts):
        return "must be '' or an absolute ROS namespace such as '/robot1' (tokens of letters, " \
               "digits and '_')"
    return None


def _node_problem(value: Any) -> str | None:
    return name_problem(value)


ROS2_KEYS = (
    Key("enabled", (bool,), False,
        "also publish every stream as an rmw_zenoh ROS 2 topic, with the graph's liveliness "
        "tokens (ros2 topic list / echo / hz, rviz)"),
    Key("domain_id", (int,), 0, "ROS_DOMAIN_ID of the ROS 2 system (0-232)",
        schema.in_range(0, 232)),
    Key("namespace", (str,), "", "ROS namespace of the topics and nodes ('' or '/name')",
        _namespace_problem),
    Key("node", (str,), "percept",
        "ROS node name of the daemon (a worker's node is <node>_<worker>)", _node_problem),
)


@dataclass(frozen=True)
class Ros2Config:
    enabled: bool = False
    domain_id: int = 0
    namespace: str = ""
    node: str = "percept"

    def topic(self, *parts: str) -> str:
        """The topic ``/<namespace>/<parts...>``."""
        return topic_name(self.namespace, *parts)


def parse_ros2(table: Mapping[str, Any], path: str) -> Ros2Config:
    """The ``[ros2]`` table of the config file at ``path``."""
    try:
        values = schema.apply(ROS2_KEYS, table)
    except SchemaError as exc:
        raise ConfigError(path, str(exc), key=f"ros2.{exc.key}") from exc
    return Ros2Config(**values)


def topic_name(namespace: str, *parts: str) -> str:
    """``/<namespace>/<part>/<part>...`` (an empty namespace left out)."""
    chunks = [c for c in (namespace.strip("/"), *parts) if c]
    return "/" + "/".join(chunks)


ROS_INPUT = "ros2:"
_DDS_TYPE_RE = re.compile(r"^([A-Za-z0-9_]+)::([A-Za-z0-9_]+)::dds_::([A-Za-z0-9_]+)_$")


def topic_problem(topic: str) -> str | None:
    """Why ``topic`` is not an absolute ROS topic name (``/a/b``), or None."""
    parts = topic[1:].split("/") if topic.startswith("/") else []
    if not parts or any(name_problem(p) for p in parts):
        return (f"{topic!r} is not an absolute ROS topic name (e.g. /ambient/temperature: "
                "tokens of letters, digits and '_')")
    return None


def input_key(spec: str, domain_id: int) -> str:
    """An input's key expression: ``ros2:/ambient/temperature`` is that ROS topic's rmw_zenoh
    data key, any type (``<domain>/ambient/temperature/*/*``: the type and its hash are the
    last two chunks); anything else is a Zenoh key expression already. Raises ValueError for
    a ``ros2:`` spec that names no topic (configs check first: :func:`topic_problem`)."""
    if not spec.startswith(ROS_INPUT):
        return spec
    topic = spec[len(ROS_INPUT):]
    problem = topic_problem(topic)
    if problem:
        raise ValueError(problem)
    return f"{domain_id}/{topic[1:]}/*/*"


def msgtype_of_key(key: str) -> str | None:
    """The ROS type of an rmw_zenoh data key (``.../sensor_msgs::msg::dds_::Range_/RIHS01_..``
    -> ``sensor_msgs/msg/Range``), or None when the key is not one."""
    parts = key.split("/")
    if len(parts) < 4:
        return None
    match = _DDS_TYPE_RE.match(parts[-2])
    if match is None or not (parts[-1].startswith("RIHS01_")
                             or parts[-1] == "TypeHashNotSupported"):
        return None
    return "/".join(match.groups())


def topic_of_key(key: str) -> str | None:
    """The topic of an rmw_zenoh data key (``0/sonar_front/range/<type>/<hash>`` ->
    ``/sonar_front/range``), or None when the key is not one."""
    if msgtype_of_key(key) is None:
        return None
    parts = key.split("/")
    return "/" + "/".join(parts[1:-2]) if len(parts) > 3 and parts[0].isdigit() else None


def dds_type(msgtype: str) -> str:
    """``sensor_msgs/msg/Range`` -> ``sensor_msgs::msg::dds_::Range_``."""
    package, sub, name = msgtype.split("/")
    return f"{package}::{sub}::dds_::{name}_"


def data_key(domain_id: int, topic: str, msgtype: str, type_hash: str) -> str:
    """The key rmw_zenoh publishes ``topic`` on: ``0/sonar_front/range/sensor_msgs::msg::
    dds_::Range_/RIHS01_...``."""
    inner = topic[1:] if topic.startswith("/") else topic
    inner = inner[:-1] if inner.endswith("/") else inner
    return f"{domain_id}/{inner}/{dds_type(msgtype)}/{type_hash}"


def mangle(name: str) -> str:
    """A name as a token part: every ``/`` as ``%``; ``""`` (unset) as ``/``'s ``%``."""
    return (name or "/").replace("/", "%")


def unmangle(part: str) -> str:
    return part.replace("%", "/")


@dataclass(frozen=True)
class QoS:
    """A ROS 2 QoS profile as far as rmw_zenoh's token carries it (durations infinite,
    liveliness AUTOMATIC: the rmw defaults, printed empty)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = DEFAULT_DEPTH

    def encode(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr``: each field empty where it is the default."""
        def field(value: int, default: int) -> str:
            return "" if value == default else str(value)

        return (f"{field(self.reliability, RELIABLE)}:{field(self.durability, VOLATILE)}:"
                f"{field(self.history, KEEP_LAST)},{field(self.depth, DEFAULT_DEPTH)}"
                ":,:,:,,")


def parse_qos(text: str) -> QoS:
    """A token's QoS string back to a profile (empty fields: rmw_zenoh's defaults); raises
    ValueError when it is not one (``keyexpr_to_qos``: at least 6 ``:`` parts)."""
    parts = text.split(":")
    if len(parts) < 6:
        raise ValueError(f"not an rmw_zenoh QoS string: {text!r}")
    history = parts[2].split(",")
    if len(history) != 2:
        raise ValueError(f"not an rmw_zenoh QoS string (history): {text!r}")

    def number(value: str, default: int) -> int:
        return default if value == "" else int(value)

    return QoS(number(parts[0], RELIABLE), number(parts[1], VOLATILE),
               number(history[0], KEEP_LAST), number(history[1], DEFAULT_DEPTH))


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str,
               enclave: str = "/") -> str:
    """A node's liveliness token (its id twice: node and entity)."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/{NODE}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node}")


def entity_token(kind: str, domain_id: int, zid: str, node_id: int, entity_id: int,
                 namespace: str, node: str, topic: str, msgtype: str, type_hash: str,
                 qos: QoS, enclave: str = "/") -> str:
    """A publisher's (``MP``) or subscription's (``MS``) liveliness token."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node}/{mangle(topic)}/{dds_type(msgtype)}/{type_hash}/"
            f"{qos.encode()}")


@dataclass(frozen=True)
class Token:
    """A parsed graph token (a node's: ``topic`` etc. empty)."""

    domain_id: int
    zid: str
    node_id: str
    entity_id: str
    kind: str
    enclave: str
    namespace: str
    node: str
    topic: str = ""
    dds_type: str = ""
    type_hash: str = ""
    qos: QoS | None = None

    @property
    def msgtype(self) -> str:
        """``sensor_msgs::msg::dds_::Range_`` -> ``sensor_msgs/msg/Range``."""
        package, sub, _, name = self.dds_type.split("::")
        return f"{package}/{sub}/{name[:-1]}"


def parse_token(key: str) -> Token | None:
    """A ``@ros2_lv`` key as rmw_zenoh's graph reads it (``Entity::make`` from a key
    expression: no empty part, 9 parts for a node, 13 for a topic entity); None when it is
    not one."""
    parts = key.split("/")
    if len(parts) not in (9, 13) or parts[0] != ADMIN_SPACE or "" in parts:
        return None
    if not parts[1].isdigit():
        return None
    head = Token(int(parts[1]), parts[2], parts[3], parts[4], parts[5], unmangle(parts[6]),
                 unmangle(parts[7]), parts[8])
    if len(parts) == 9:
        return head if head.kind == NODE else None
    if head.kind not in (PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT):
        return None
    try:
        qos = parse_qos(parts[12])
    except ValueError:
        return None
    return Token(**{**head.__dict__, "topic": unmangle(parts[9]), "dds_type": parts[10],
                    "type_hash": parts[11], "qos": qos})


def gid_of(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives the entity whose token this is."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
