"""The ``[bus]`` table: where the daemon's Zenoh session listens and connects, and the key
prefix; the name rules every key chunk follows (device and worker names, the prefix)."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from bus import schema
from bus.errors import ConfigError, zenoh_error_text
from bus.ros2 import Ros2Config
from bus.schema import Key, SchemaError

__all__ = ["BUS_KEYS", "DEFAULT_LISTEN", "BusConfig", "key_chunk", "parse_bus", "table"]

NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]{0,63}$")
DEFAULT_LISTEN = "tcp/127.0.0.1:7448"


def key_chunk(value: Any) -> str | None:
    if NAME_RE.match(value):
        return None
    return "must be 1-64 characters of letters, digits, '_' or '-' (it becomes a Zenoh key chunk)"


ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial)/\S+$")


def _endpoints(value: Any) -> str | None:
    for item in value:
        if not isinstance(item, str) or not ENDPOINT_RE.match(item):
            return (f"{item!r} is not a Zenoh endpoint (protocol/address, "
                    "e.g. tcp/127.0.0.1:7448)")
    return None


def _prefix_safe(value: Any) -> str | None:
    chunks = value.split("/")
    if all(NAME_RE.match(c) for c in chunks):
        return None
    return "must be '/'-separated chunks of letters, digits, '_' or '-' (no wildcards, no '@')"


BUS_KEYS = (
    Key("prefix", (str,), "robot", "first chunks of every key expression", _prefix_safe),
    Key("mode", (str,), "router",
        "Zenoh mode of the daemon: router (routes for the tools and workers that connect), "
        "peer or client",
        schema.one_of("peer", "client", "router")),
    Key("listen", (list,), [DEFAULT_LISTEN],
        "Zenoh endpoints to listen on; loopback only by default", _endpoints),
    Key("connect", (list,), [], "Zenoh endpoints to connect to (a router, other peers)",
        _endpoints),
    Key("multicast_scouting", (bool,), False,
        "announce and discover over UDP multicast (off: nothing leaves the robot)"),
    Key("zenoh_config", (str,), "",
        "path to a Zenoh JSON5 config file, relative to this file; keys above override it"),
)


@dataclass(frozen=True)
class BusConfig:
    prefix: str = "robot"
    mode: str = "router"
    listen: tuple[str, ...] = (DEFAULT_LISTEN,)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    zenoh_config: str = ""
    ros2: Ros2Config = Ros2Config()     # the [ros2] table (bus.ros2.parse_ros2)


def table(path: str, data: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(path, f"[{name}] must be a table", key=name)
    return value


def parse_bus(table: Mapping[str, Any], path: str) -> BusConfig:
    """The ``[bus]`` table of the config file at ``path`` (``zenoh_config`` resolved relative
    to it and checked to load)."""
    try:
        bus_values = schema.apply(BUS_KEYS, table)
    except SchemaError as exc:
        raise ConfigError(path, str(exc), key=f"bus.{exc.key}") from exc
    zenoh_config = bus_values["zenoh_config"]
    if zenoh_config and not os.path.isabs(zenoh_config):
        zenoh_config = os.path.join(os.path.dirname(os.path.abspath(path)), zenoh_config)
    if zenoh_config and not os.path.isfile(zenoh_config):
        raise ConfigError(path, f"no such file: {zenoh_config}", key="bus.zenoh_config")
    if zenoh_config:
        import zenoh

        try:
            zenoh.Config.from_file(zenoh_config)
        except (zenoh.ZError, ValueError) as exc:
            raise ConfigError(path, f"{zenoh_config}: not a valid Zenoh config: "
                              f"{zenoh_error_text(exc)}",
                              key="bus.zenoh_config") from exc
    return BusConfig(bus_values["prefix"], bus_values["mode"], tuple(bus_values["listen"]),
                    tuple(bus_values["connect"]), bus_values["multicast_scouting"],
                    zenoh_config)
