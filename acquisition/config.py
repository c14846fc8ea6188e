"""The daemon's TOML config: ``[bus]``, ``[sim]`` and one ``[[device]]`` table per device.

Every problem is refused at start with a message naming the file, the device and the key
(:class:`ConfigError`, exit status 2). Device kinds contribute their own keys through the
registry (:mod:`acquisition.registry`).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from typing import Any

from acquisition.device_config import Config, DeviceConfig, SimConfig
from acquisition.errors import ConfigError
from bus import schema
from bus.config import key_chunk, parse_bus
from bus.config import table as _table
from bus.ros2 import ROS_INPUT, name_problem, parse_ros2, topic_problem
from bus.schema import Key, SchemaError

SIM_KEYS = (
    Key("air_temperature_c", (float,), 20.0, "air temperature of the simulated world [C]"),
    Key("speed_m_s", (float,), 0.15, "speed of the simulated robot along its path [m/s]",
        schema.in_range(0.0, 2.0)),
    Key("link_dir", (str,), "",
        "directory for the twins' port symlinks (default: a fresh temporary directory)"),
    Key("seed", (int,), 0, "random seed of the twins' noise and faults"),
    Key("scenario", (str,), "none",
        "scripted movers and lights of the simulated room (sims.scenario), seen by every "
        "twin: none, or security (people and a mouse cross the room, the lights go off and "
        "drift); the names are the simulator's, checked where twins are built "
        "(percept.config)"),
    Key("twin_process", (bool,), False,
        "the daemon serves the twins that meet their sessions through the operating system "
        "(ptys, the IIO tree's files) from one child process, off its interpreter lock; "
        "simulated I2C and SPI converters stay in the daemon, cameras have their own"),
)

COMMON_DEVICE_KEYS = (
    Key("name", (str,), schema.REQUIRED, "unique device name; a Zenoh key chunk", key_chunk),
    Key("kind", (str,), schema.REQUIRED, "device kind (see the kinds below)"),
    Key("twin", (bool,), False, "serve this device from its software twin"),
    Key("frame_id", (str,), "", "frame_id in published headers (default: the name)"),
    Key("mount", (list,), [0.0, 0.0, 0.0],
        "mounting pose on the robot [x m, y m, yaw degrees], used by the twin",
        schema.list_of(float, 3)),
    Key("stale_timeout_s", (float,), 0.0,
        "no measurement for this long marks the device STALE (0: 5 update periods, >= 0.5 s)"),
    Key("reopen_after_s", (float,), 2.0,
        "a device STALE this long is closed and reopened"),
    Key("reconnect_min_s", (float,), 0.1, "first reconnect back-off [s]", schema.positive),
    Key("reconnect_max_s", (float,), 5.0, "back-off cap [s]", schema.positive),
    Key("faults", (dict,), {}, "twin only: fault injection table (see below)"),
)

FAULT_KEYS = (
    Key("stray_rate", (float,), 0.0, "probability per frame of a stray 0xFF byte",
        schema.in_range(0, 1)),
    Key("drop_cr_rate", (float,), 0.0, "probability per frame of a lost terminator",
        schema.in_range(0, 1)),
    Key("truncate_rate", (float,), 0.0, "probability per frame of a cut-short frame",
        schema.in_range(0, 1)),
    Key("garbage_rate", (float,), 0.0, "probability per frame of a burst of random bytes",
        schema.in_range(0, 1)),
    Key("garbage_on_plug", (bool,), True, "line noise when the port is (re)plugged"),
    Key("bad_crc_rate", (float,), 0.0, "telegram devices: probability of a reply with a bad CRC",
        schema.in_range(0, 1)),
    Key("nak_rate", (float,), 0.0, "telegram devices: probability of a NAK to a good request",
        schema.in_range(0, 1)),
    Key("drop_reply_rate", (float,), 0.0,
        "telegram devices: probability of an acknowledged request left unanswered",
        schema.in_range(0, 1)),
)


def parse(data: Mapping[str, Any], path: str) -> Config:
    """Validate a parsed TOML document."""
    from acquisition.registry import kind_keys, kind_names, validate_devices

    for top in data:
        if top not in ("bus", "ros2", "sim", "device", "worker"):
            raise ConfigError(path, "unknown top-level table (known: bus, ros2, sim, device, "
                              "worker)", key=top)
    bus = dataclasses.replace(parse_bus(_table(path, data, "bus"), path),
                              ros2=parse_ros2(_table(path, data, "ros2"), path))
    try:
        sim = SimConfig(**schema.apply(SIM_KEYS, _table(path, data, "sim")))
    except SchemaError as exc:
        raise ConfigError(path, str(exc), key=f"sim.{exc.key}") from exc

    raw_devices = data.get("device", [])
    if not isinstance(raw_devices, list):
        raise ConfigError(path, "use [[device]] (an array of tables)", key="device")
    devices: list[DeviceConfig] = []
    seen: set[str] = set()
    for index, table in enumerate(raw_devices):
        label = str(table.get("name", f"#{index + 1}")) if isinstance(table, dict) else None
        if not isinstance(table, dict):
            raise ConfigError(path, "each [[device]] must be a table", device=f"#{index + 1}")
        kind = table.get("kind")
        if kind is None:
            raise ConfigError(path, "missing required key", device=label, key="kind")
        if not isinstance(kind, str):
            raise ConfigError(path, f"must be a string, got {kind!r}", device=label, key="kind")
        if kind not in kind_names():
            raise ConfigError(path, f"unknown kind {kind!r} (known: {', '.join(kind_names())})",
                              device=label, key="kind")
        keys = COMMON_DEVICE_KEYS + kind_keys(kind)
        try:
            values = schema.apply(keys, table)
        except SchemaError as exc:
            raise ConfigError(path, str(exc), device=label, key=exc.key) from exc
        name = values.pop("name")
        problem = name_problem(name) if bus.ros2.enabled else None
        if problem:
            raise ConfigError(path, problem, device=name, key="name")
        if name in seen:
            raise ConfigError(path, "duplicate device name", device=name, key="name")
        seen.add(name)
        faults = values.pop("faults")
        try:
            faults = schema.apply(FAULT_KEYS, faults)
        except SchemaError as exc:
            raise ConfigError(path, str(exc), device=name, key=f"faults.{exc.key}") from exc
        common = {k.name for k in COMMON_DEVICE_KEYS}
        params = {k: v for k, v in values.items() if k not in common}
        _check_ros_inputs(path, name, params)
        devices.append(DeviceConfig(
            name=name, kind=values["kind"], twin=values["twin"],
            frame_id=values["frame_id"] or name, mount=tuple(values["mount"]),
            stale_timeout_s=values["stale_timeout_s"], reopen_after_s=values["reopen_after_s"],
            reconnect_min_s=values["reconnect_min_s"], reconnect_max_s=values["reconnect_max_s"],
            faults=faults, params=params))
    config = Config(path, bus, sim, tuple(devices))
    validate_devices(config)
    return config


def _check_ros_inputs(path: str, owner: str, params: Mapping[str, Any]) -> None:
    """An input key (``*_key``) naming a ROS 2 topic (``ros2:/a/b``) names a valid one."""
    for key, value in params.items():
        if key.endswith("_key") and isinstance(value, str) and value.startswith(ROS_INPUT):
            problem = topic_problem(value[len(ROS_INPUT):])
            if problem:
                raise ConfigError(path, problem, device=owner, key=key)


def read_toml(path: str) -> dict[str, Any]:
    """The TOML document at ``path`` (a :class:`ConfigError` naming it when unreadable)."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except OSError as exc:
        raise ConfigError(path, f"cannot read: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, f"not valid TOML: {exc}") from exc


def load(path: str) -> Config:
    """Read and validate the devices' side of the config file at ``path`` (its
    ``[[worker]]`` tables are the application's: :func:`percept.config.load`)."""
    return parse(read_toml(path), path)
