"""rmw_zenoh's strings for one Range topic, worked out from its sources (ros2/rmw_zenoh,
``rmw_zenoh_cpp/src/detail/``, line numbers of rolling@bfc065f8: the same code as the jazzy
0.2.x releases), against :mod:`bus.ros2`.

The example: domain 0, the zid of rmw_zenoh's ``docs/design.md`` example
(``8b20917502ee955ac4476e0266340d5c``), node ``percept`` with no namespace and no enclave
(rcl passes ``/`` for both), node id 0, publisher id 1 (one counter per context from 0,
``rmw_context_impl_s.cpp`` L97, L371-375), topic ``/sonar_front/range``, BEST_EFFORT,
VOLATILE, KEEP_LAST depth 10.
"""

from __future__ import annotations

import pytest

from bus import attachment, messages, ros2
from bus.errors import ConfigError

ZID = "8b20917502ee955ac4476e0266340d5c"
RANGE_HASH = "RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a"

# liveliness_utils.cpp: ADMIN_SPACE "@ros2_lv", NODE_STR "NN" (L98-125); the parts in the
# order of KeyexprIndex (L98-113); the node's id as both Nid and Id (rmw_node_data.cpp
# L40-44); mangle_name '/' -> '%' (L656-667): enclave '/' and namespace '/' are '%'.
NODE_TOKEN = f"@ros2_lv/0/{ZID}/0/0/NN/%/%/percept"
# ... plus topic (mangled: %sonar_front%range), type (_create_type_name,
# type_support_common.cpp L42-46), hash, and qos_to_keyexpr (L237-298): reliability 2
# (BEST_EFFORT), durability VOLATILE = rmw_zenoh's default (empty), history KEEP_LAST
# (default: empty), depth 10, durations and liveliness at their defaults (empty).
PUBLISHER_TOKEN = (f"@ros2_lv/0/{ZID}/0/1/MP/%/%/percept/%sonar_front%range/"
                   f"sensor_msgs::msg::dds_::Range_/{RANGE_HASH}/2::,10:,:,:,,")
# TopicInfo::TopicInfo (L74-92): domain, the topic with its leading '/' stripped
# (strip_slashes, L59-71), type, hash.
DATA_KEY = f"0/sonar_front/range/sensor_msgs::msg::dds_::Range_/{RANGE_HASH}"
# Entity::Entity L446-452: simplified_XXH3_128bits of the token, low64 then high64.
PUBLISHER_GID = bytes.fromhex("942745e22276042e84220c2606a302e7")


def test_range_hash_is_jazzys():
    assert messages.type_hash(messages.RANGE) == RANGE_HASH


def test_golden_node_token_publisher_token_and_data_key():
    assert ros2.node_token(0, ZID, 0, "", "percept") == NODE_TOKEN
    qos = ros2.QoS(ros2.BEST_EFFORT, ros2.VOLATILE, ros2.KEEP_LAST, 10)
    token = ros2.entity_token(ros2.PUBLISHER, 0, ZID, 0, 1, "", "percept",
                              "/sonar_front/range", messages.RANGE, RANGE_HASH, qos)
    assert token == PUBLISHER_TOKEN
    assert ros2.data_key(0, "/sonar_front/range", messages.RANGE, RANGE_HASH) == DATA_KEY
    assert ros2.gid_of(token) == PUBLISHER_GID


def test_attachment_of_the_golden_publisher():
    # attachment_helpers.cpp (jazzy >= 0.2.4): int64 seq, int64 source timestamp, the GID
    # as a length-prefixed 16-byte sequence (zenoh-cpp serialises std::array so)
    data = attachment.encode(1, 1735000000123456789, PUBLISHER_GID)
    assert data.hex() == ("0100000000000000" "154da9c44ef51318" "10"
                          "942745e22276042e84220c2606a302e7")


@pytest.mark.parametrize("qos, text", [
    (ros2.QoS(ros2.RELIABLE, ros2.VOLATILE, ros2.KEEP_LAST, 10), "::,10:,:,:,,"),   # rclcpp's
    (ros2.QoS(ros2.BEST_EFFORT, ros2.VOLATILE, ros2.KEEP_LAST, 5), "2::,5:,:,:,,"),  # sensor data
    (ros2.QoS(ros2.RELIABLE, ros2.TRANSIENT_LOCAL, ros2.KEEP_LAST, 1), ":1:,1:,:,:,,"),
    (ros2.QoS(), "::,:,:,:,,"),                                                    # all defaults
    (ros2.QoS(ros2.RELIABLE, ros2.VOLATILE, ros2.KEEP_ALL), "::2,:,:,:,,"),        # a replay's
])
def test_qos_strings_as_rmw_zenoh_prints_them(qos, text):
    assert qos.encode() == text
    assert ros2.parse_qos(text) == qos


def test_explicit_qos_fields_parse_like_empty_defaults():
    assert ros2.parse_qos("1:2:1,42:,:,:,,") == ros2.QoS()
    with pytest.raises(ValueError):
        ros2.parse_qos("2::,10")


def test_tokens_parse_back():
    token = ros2.parse_token(PUBLISHER_TOKEN)
    assert (token.kind, token.topic, token.msgtype, token.type_hash, token.qos.depth) == (
        "MP", "/sonar_front/range", messages.RANGE, RANGE_HASH, 10)
    assert ros2.parse_token(NODE_TOKEN).node == "percept"
    assert ros2.parse_token("@ros2_lv/0/x/0/0/NN/%//percept") is None     # an empty part
    assert ros2.parse_token("robot/maxbotix/sonar_front") is None


def test_topic_names_with_and_without_a_namespace():
    assert ros2.topic_name("", "sonar_front", "range") == "/sonar_front/range"
    assert ros2.topic_name("/robot1", "processing", "odometry", "odom") == \
        "/robot1/processing/odometry/odom"
    token = ros2.node_token(3, ZID, 0, "/robot1", "percept")
    assert token == f"@ros2_lv/3/{ZID}/0/0/NN/%/%robot1/percept"
    assert ros2.data_key(3, "/robot1/sonar_front/range", messages.RANGE, RANGE_HASH) == \
        f"3/robot1/sonar_front/range/sensor_msgs::msg::dds_::Range_/{RANGE_HASH}"


@pytest.mark.parametrize("name", ["sonar-front", "2nd_sonar", "a__b", "", "sonar front"])
def test_names_that_are_not_ros_names(name):
    assert ros2.name_problem(name)


@pytest.mark.parametrize("table, key", [
    ({"namespace": "robot1"}, "ros2.namespace"), ({"namespace": "/robot1/"}, "ros2.namespace"),
    ({"node": "my-node"}, "ros2.node"), ({"domain_id": 300}, "ros2.domain_id"),
    ({"enabled": "yes"}, "ros2.enabled"), ({"colour": 1}, "ros2.colour"),
])
def test_bad_ros2_tables_name_the_key(table, key):
    with pytest.raises(ConfigError) as caught:
        ros2.parse_ros2(table, "/etc/percept.toml")
    assert caught.value.key == key and caught.value.path == "/etc/percept.toml"
