"""Topic names of recorded streams.

A stream's topic in a bag is its ROS 2 topic under the [ros2] mapping (whether or not
[ros2] is enabled, with its namespace), so a bag of percept and one of ``ros2 bag record``
name the same stream alike; a key with no mapping keeps its own name:

    <prefix>/<kind>/<device>/<stream>       /<namespace>/<device>/<stream>
    <prefix>/processing/<worker>/<stream..> /<namespace>/processing/<worker>/<stream..>
    <prefix>/<kind>/<device>/diagnostics    /<key>   (ROS merges them all on /diagnostics)
    <prefix>/sim/..., anything else         /<key>
    rmw_zenoh data key (ros2:/topic)        its topic
"""

from __future__ import annotations

from bus.ros2 import DIAGNOSTICS_TOPIC, Ros2Config, topic_of_key

__all__ = ["bag_topic", "key_chunks", "ros_topic"]


def key_chunks(key: str, prefix: str) -> list[str] | None:
    """The chunks of ``key`` after ``prefix`` (which may have several chunks, ``a/b``):
    ``robot/maxbotix/sonar_front/range`` -> ``["maxbotix", "sonar_front", "range"]``; None
    for a key outside the prefix."""
    if not key.startswith(prefix + "/"):
        return None
    return key[len(prefix) + 1:].split("/")


def ros_topic(key: str, prefix: str, ros2: Ros2Config) -> str | None:
    """The ROS 2 topic the daemon mirrors ``key`` on (``/diagnostics`` for a device's
    diagnostics), or None for keys it does not mirror."""
    parts = key_chunks(key, prefix)
    if parts is None:
        return None
    if parts[0] == "processing" and len(parts) >= 3:
        return ros2.topic("processing", *parts[1:])
    if parts[0] in ("sim", "daemon") or len(parts) != 3:
        return None
    return DIAGNOSTICS_TOPIC if parts[2] == "diagnostics" else ros2.topic(parts[1], parts[2])


def bag_topic(key: str, prefix: str, ros2: Ros2Config) -> str:
    """The topic ``key`` is recorded under."""
    topic = topic_of_key(key)          # an rmw_zenoh data key
    if topic is not None:
        return topic
    topic = ros_topic(key, prefix, ros2)
    return "/" + key if topic is None or topic == DIAGNOSTICS_TOPIC else topic
