"""RIHS01 type hashes of ROS 2 message types, computed as rosidl computes them.

rmw_zenoh puts a type's hash in every key and liveliness token, and a ROS 2 subscriber only
matches a publisher whose hash equals its own, so the hash must be exactly the one the ROS
build tools derive from the same definitions. The algorithm, as specified:

* REP 2011 "Evolving Message Types", which defines the ROS Interface Hashing Standard
  (RIHS), version 01: https://ros.org/reps/rep-2011.html
* its reference implementation, ``rosidl_generator_type_description`` in
  https://github.com/ros2/rosidl (``calculate_type_hash`` and the ``FIELD_TYPE_*`` table),
  which ``rcl_calculate_type_hash`` must agree with;
* the field type ids of ``type_description_interfaces/msg/FieldType.msg``
  (https://github.com/ros2/rcl_interfaces).

In short: a type is described by a ``type_description_interfaces/msg/TypeDescription``, the
type's own ``IndividualTypeDescription`` (its name and its fields, in declaration order; no
constants, no comments) plus those of every type it references, directly or through other
types, sorted by name. A field is its name and a ``FieldType``: ``type_id`` (the value type's
id, plus 48 for a fixed-size array, 96 for a bounded sequence, 144 for an unbounded one),
``capacity`` (the array size or sequence bound, else 0), ``string_capacity`` (the bound of a
``string<=N``, else 0) and ``nested_type_name`` (``pkg/msg/Name`` of a nested type, else
empty). Field default values are dropped. The description is serialised as JSON with the keys
in that order (not sorted), ASCII only, no indentation and the separators ``", "`` and
``": "``; RIHS01 is ``"RIHS01_"`` followed by the lowercase hex SHA-256 of its UTF-8 bytes.

The definitions come as rosbags parses them (``Typestore.fielddefs``, or what
``rosbags.typesys.get_types_from_msg`` returns): ``{"pkg/msg/Name": (constants, fields)}``
with ``fields`` a list of ``(name, (nodetype, ...))``. They are taken as .msg definitions:
rosidl turns a .msg ``char`` into IDL ``uint8`` and a .msg ``byte`` into ``octet``, so those
hash as UINT8 (3) and BYTE (16). A type without fields gets rosidl's placeholder member
``uint8 structure_needs_at_least_one_member``, as its generated IDL does.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

PREFIX = "RIHS01_"

# type_description_interfaces/msg/FieldType.msg: the value types' ids ...
NESTED_TYPE = 1
VALUE_TYPE_IDS = {
    "int8": 2,
    "uint8": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,      # IDL float
    "float64": 11,      # IDL double
    "float128": 12,     # IDL long double
    "char": 3,          # .msg char is IDL uint8 (rosidl_adapter); IDL char would be 13
    "wchar": 14,
    "bool": 15,         # IDL boolean
    "byte": 16,         # IDL octet
    "string": 17,
    "wstring": 18,
}
BOUNDED_STRING = 21
BOUNDED_WSTRING = 22
# ... and what a container adds to them
ARRAY_OFFSET = 48
BOUNDED_SEQUENCE_OFFSET = 96
UNBOUNDED_SEQUENCE_OFFSET = 144

EMPTY_STRUCTURE_MEMBER = "structure_needs_at_least_one_member"

# rosbags' node types (rosbags.typesys.base.Nodetype), as plain ints so that a definition
# from any rosbags version that keeps them compares equal
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4


def field_type(desc: tuple) -> dict[str, Any]:
    """The ``FieldType`` of one field, from its rosbags description."""
    capacity = 0
    offset = 0
    if desc[0] == _ARRAY:
        (desc, capacity), offset = desc[1], ARRAY_OFFSET
    elif desc[0] == _SEQUENCE:
        desc, capacity = desc[1]
        offset = BOUNDED_SEQUENCE_OFFSET if capacity else UNBOUNDED_SEQUENCE_OFFSET
    string_capacity = 0
    nested = ""
    if desc[0] == _NAME:
        type_id, nested = NESTED_TYPE, desc[1]
    elif desc[0] == _BASE:
        name, bound = desc[1]
        if name in ("string", "wstring") and bound:
            type_id = BOUNDED_STRING if name == "string" else BOUNDED_WSTRING
            string_capacity = bound
        else:
            type_id = VALUE_TYPE_IDS[name]
    else:
        raise ValueError(f"not a field's value type: {desc!r}")
    return {"type_id": offset + type_id, "capacity": capacity,
            "string_capacity": string_capacity, "nested_type_name": nested}


def individual_description(msgtype: str, definitions: Mapping[str, tuple]) -> dict[str, Any]:
    """The ``IndividualTypeDescription`` of one type (its fields, without defaults)."""
    try:
        _constants, fields = definitions[msgtype][:2]
    except KeyError:
        raise KeyError(f"no definition of {msgtype}") from None
    fields = list(fields) or [(EMPTY_STRUCTURE_MEMBER, (_BASE, ("uint8", 0)))]
    return {"type_name": msgtype,
            "fields": [{"name": name, "type": field_type(desc)} for name, desc in fields]}


def type_description(msgtype: str, definitions: Mapping[str, tuple]) -> dict[str, Any]:
    """The hashable ``TypeDescription``: the type and every type it references, by name."""
    top = individual_description(msgtype, definitions)
    referenced: dict[str, dict[str, Any]] = {}
    pending = [f["type"]["nested_type_name"] for f in top["fields"]]
    while pending:
        name = pending.pop()
        if not name or name in referenced:
            continue
        referenced[name] = individual_description(name, definitions)
        pending.extend(f["type"]["nested_type_name"] for f in referenced[name]["fields"])
    return {"type_description": top,
            "referenced_type_descriptions": [referenced[name] for name in sorted(referenced)
                                             if name != msgtype]}


def hashable_json(description: Mapping[str, Any]) -> str:
    """The JSON text RIHS01 hashes: keys in order, ASCII, ``", "`` and ``": "``."""
    return json.dumps(description, ensure_ascii=True, allow_nan=False, indent=None,
                      separators=(", ", ": "), sort_keys=False)


def rihs01(msgtype: str, definitions: Mapping[str, tuple]) -> str:
    """``RIHS01_<sha256 hex>`` of ``msgtype``, given the definitions of it and its
    references (``{"pkg/msg/Name": (constants, fields)}``, rosbags' form)."""
    text = hashable_json(type_description(msgtype, definitions))
    return PREFIX + hashlib.sha256(text.encode("utf-8")).hexdigest()
