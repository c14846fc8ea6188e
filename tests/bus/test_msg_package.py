"""The committed ROS 2 interface package percept_msgs/ and the RIHS01 hashes of its types."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import pytest
from rosbags.typesys import get_types_from_msg

from bus import messages, msg_package, rihs01

PACKAGE_DIR = msg_package.DEFAULT_OUT
CUSTOM = sorted(messages.CUSTOM_TYPES)
# every standard type the project publishes (bus/messages.py's constants)
STANDARD = sorted({
    messages.RANGE, messages.LASER_SCAN, messages.IMAGE, messages.CAMERA_INFO,
    messages.JOINT_STATE, messages.DIAGNOSTIC_ARRAY, messages.ODOMETRY, messages.OCCUPANCY_GRID,
    messages.POSE_WITH_COVARIANCE, messages.POINT_CLOUD2, messages.TEMPERATURE,
})

# rosidl_adapter's naming rules (parser.py): a .msg it would refuse fails colcon build
FIELD_NAME = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
CONSTANT_NAME = re.compile(r"^[A-Z]([A-Z0-9_]?[A-Z0-9]+)*$")
MESSAGE_NAME = re.compile(r"^[A-Z][A-Za-z0-9]*$")


@pytest.fixture(scope="module")
def rendered() -> dict[str, str]:
    return msg_package.render()


def test_committed_package_is_what_the_generator_renders(rendered):
    differ = msg_package.differences(PACKAGE_DIR, rendered)
    assert not differ, f"percept_msgs/ is stale ({differ}): run python -m bus.msg_package"


def test_check_flags_an_edited_definition(tmp_path, capsys):
    """--check fails once CUSTOM_TYPES and the files part: a changed, a missing and a
    stale generated file."""
    assert msg_package.main(["--out", str(tmp_path)]) == 0
    assert msg_package.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "msg/PsdSpot.msg").write_text(msg_package.MSG_HEADER + "float64 position\n")
    (tmp_path / "msg/WallSegment.msg").unlink()
    (tmp_path / "msg/Removed.msg").write_text(msg_package.MSG_HEADER + "bool x\n")
    capsys.readouterr()
    assert msg_package.main(["--check", "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert all(name in out for name in ("PsdSpot.msg", "WallSegment.msg", "Removed.msg"))
    assert msg_package.main(["--out", str(tmp_path)]) == 0
    assert not (tmp_path / "msg/Removed.msg").exists()
    assert msg_package.main(["--check", "--out", str(tmp_path)]) == 0


def test_package_xml(rendered):
    root = ET.fromstring((PACKAGE_DIR / "package.xml").read_bytes())
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "percept_msgs"
    assert root.findtext("version") == msg_package.project_version()
    assert re.fullmatch(r"\d+\.\d+\.\d+", root.findtext("version"))
    assert root.find("maintainer").get("email") and root.findtext("license")

    def texts(tag):
        return sorted(e.text for e in root.findall(tag))

    assert texts("buildtool_depend") == ["ament_cmake", "rosidl_default_generators"]
    assert texts("exec_depend") == ["rosidl_default_runtime"]
    assert texts("member_of_group") == ["rosidl_interface_packages"]
    assert root.findtext("export/build_type") == "ament_cmake"
    # the packages the definitions reference: Header everywhere, Time in FrameInfo
    assert texts("depend") == ["builtin_interfaces", "std_msgs"]
    assert texts("depend") == msg_package.dependencies()


def test_dependencies_scan_field_types():
    types = {"percept_msgs/msg/A": "geometry_msgs/Point[] p\nB b\npercept_msgs/B[3] c\n",
             "percept_msgs/msg/B": "std_msgs/Header[<=2] h\nbuiltin_interfaces/Time t\n"}
    assert msg_package.dependencies(types) == ["builtin_interfaces", "geometry_msgs",
                                               "std_msgs"]


def test_cmakelists_lists_every_msg(rendered):
    text = (PACKAGE_DIR / "CMakeLists.txt").read_text()
    call = re.search(r"rosidl_generate_interfaces\(\$\{PROJECT_NAME\}(.*?)\)", text, re.S)
    assert call, text
    listed = re.findall(r'"(msg/[A-Za-z0-9]+\.msg)"', call.group(1))
    on_disk = sorted(p.relative_to(PACKAGE_DIR).as_posix()
                     for p in PACKAGE_DIR.glob("msg/*.msg"))
    assert listed == on_disk == sorted(msg_package.msg_path(name) for name in CUSTOM)
    deps = msg_package.dependencies()
    assert f"DEPENDENCIES {' '.join(deps)}" in call.group(1)
    assert all(f"find_package({dep} REQUIRED)" in text for dep in deps)
    assert "project(percept_msgs)" in text and "ament_package()" in text


@pytest.mark.parametrize("msgtype", CUSTOM)
def test_msg_file_parses_and_hashes_as_registered(msgtype):
    text = (PACKAGE_DIR / msg_package.msg_path(msgtype)).read_text()
    assert text == msg_package.MSG_HEADER + messages.CUSTOM_TYPES[msgtype]
    parsed = get_types_from_msg(text, msgtype)
    assert parsed[msgtype] == messages.TYPESTORE.fielddefs[msgtype]
    # rosidl would accept the names
    assert MESSAGE_NAME.match(msgtype.rsplit("/", 1)[1])
    consts, fields = parsed[msgtype]
    assert all(CONSTANT_NAME.match(name) for name, _, _ in consts)
    assert all(FIELD_NAME.match(name) for name, _ in fields)
    # the .msg file, parsed afresh, hashes as the registered type does
    definitions = {**messages.TYPESTORE.fielddefs, **parsed}
    assert rihs01.rihs01(msgtype, definitions) == messages.type_hash(msgtype)


@pytest.mark.parametrize("msgtype", CUSTOM + STANDARD)
def test_rihs01_equals_rosbags(msgtype):
    assert (rihs01.rihs01(msgtype, messages.TYPESTORE.fielddefs)
            == messages.TYPESTORE.hash_rihs01(msgtype))


def test_rihs01_golden_string():
    """std_msgs/msg/String, as rmw_zenoh's docs/design.md quotes it in its key examples
    (``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``)."""
    assert rihs01.rihs01("std_msgs/msg/String", messages.TYPESTORE.fielddefs) == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert messages.type_hash("std_msgs/msg/String") == rihs01.rihs01(
        "std_msgs/msg/String", messages.TYPESTORE.fielddefs)


def test_rihs01_golden_service_add_two_ints():
    """example_interfaces/srv/AddTwoInts, as rmw_zenoh's docs/design.md quotes it
    (``2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/RIHS01_e118...``): nesting
    three levels deep, bounded sequences (``[<=1]``), constants left out, and ServiceEventInfo's
    ``char[16] client_gid``, a .msg ``char`` that rosidl makes ``uint8`` (rosbags 0.11.9 hashes
    it as FIELD_TYPE_CHAR and gets this one wrong)."""
    base, name, seq = 1, 2, 4
    srv = "example_interfaces/srv/AddTwoInts"
    definitions = {
        **messages.TYPESTORE.fielddefs,
        f"{srv}_Request": ([], [("a", (base, ("int64", 0))), ("b", (base, ("int64", 0)))]),
        f"{srv}_Response": ([], [("sum", (base, ("int64", 0)))]),
        f"{srv}_Event": ([], [
            ("info", (name, "service_msgs/msg/ServiceEventInfo")),
            ("request", (seq, ((name, f"{srv}_Request"), 1))),
            ("response", (seq, ((name, f"{srv}_Response"), 1)))]),
        srv: ([], [("request_message", (name, f"{srv}_Request")),
                   ("response_message", (name, f"{srv}_Response")),
                   ("event_message", (name, f"{srv}_Event"))]),
    }
    assert rihs01.rihs01(srv, definitions) == (
        "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a")


def test_rihs01_description_shape():
    """The description hashed: fields in order, constants and defaults gone, every type
    referenced (directly or not) once, sorted by name, an empty one with rosidl's member."""
    defs = get_types_from_msg(
        "uint8 K=1\nstring<=8 s\nint32[3] a\nfloat64[<=4] b\nx/Z[] z\nx/W w\nuint8 d 5\n",
        "x/msg/Y")
    defs.update(get_types_from_msg("x/Z z\n", "x/msg/W"))
    defs.update(get_types_from_msg("", "x/msg/Z"))
    desc = rihs01.type_description("x/msg/Y", defs)
    fields = desc["type_description"]["fields"]
    assert [f["name"] for f in fields] == ["s", "a", "b", "z", "w", "d"]
    assert [tuple(f["type"].values()) for f in fields] == [
        (21, 0, 8, ""), (6 + 48, 3, 0, ""), (11 + 96, 4, 0, ""), (1 + 144, 0, 0, "x/msg/Z"),
        (1, 0, 0, "x/msg/W"), (3, 0, 0, "")]
    referenced = desc["referenced_type_descriptions"]
    assert [d["type_name"] for d in referenced] == ["x/msg/W", "x/msg/Z"]
    assert referenced[1]["fields"] == [
        {"name": "structure_needs_at_least_one_member",
         "type": {"type_id": 3, "capacity": 0, "string_capacity": 0, "nested_type_name": ""}}]
    text = rihs01.hashable_json(desc)
    assert text.startswith('{"type_description": {"type_name": "x/msg/Y", "fields": [')
    assert "default" not in text and '"K"' not in text
