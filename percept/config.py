"""The whole config file: the devices' side (:mod:`acquisition.config`) and the workers'
(:mod:`processing.config`), composed; and the built-in simulated robot.

Neither wing reads the other's tables: acquisition accepts ``[[worker]]`` as a known table and
leaves it here, processing checks it against its kinds' declared keys.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Any

from acquisition import config as devices_config
from acquisition.config import Config
from bus.errors import ConfigError
from bus.ros2 import ROS_INPUT, name_problem, topic_problem
from processing.config import WorkerConfig, parse_workers

__all__ = ["DEFAULT_ROBOT", "RobotConfig", "load", "load_default", "parse"]

DEFAULT_ROBOT = "default_robot.toml"


@dataclass(frozen=True)
class RobotConfig(Config):
    """A config with its workers: what ``percept run`` and ``percept worker`` read."""

    workers: tuple[WorkerConfig, ...] = ()


def parse(data: Mapping[str, Any], path: str) -> RobotConfig:
    """Validate a parsed TOML document: ``[bus]``, ``[sim]``, ``[[device]]``, ``[[worker]]``."""
    base = devices_config.parse(data, path)
    _check_scenario(base)
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(Config)}
    workers = parse_workers(data, path)
    for spec in workers:             # inputs naming ROS 2 topics (ros2:/a/b) name valid ones
        for index, key in enumerate(spec.inputs):
            if key.startswith(ROS_INPUT) and topic_problem(key[len(ROS_INPUT):]):
                raise ConfigError(path, topic_problem(key[len(ROS_INPUT):]) or "",
                                  device=spec.name, key=f"inputs[{index}]")
        for key, value in spec.params.items():
            if key.endswith("_key") and str(value).startswith(ROS_INPUT):
                raise ConfigError(path, "a ROS 2 topic (ros2:/...) can be a worker's input "
                                  "(inputs) but not its " + key, device=spec.name, key=key)
    if base.bus.ros2.enabled:        # a worker's name is part of its ROS node and topics
        for spec in workers:
            problem = name_problem(spec.name)
            if problem:
                raise ConfigError(path, problem, device=spec.name, key="name")
    return RobotConfig(**fields, workers=workers)


def _check_scenario(config: Config) -> None:
    """``[sim] scenario`` names one of the simulator's (imported only when one is named)."""
    if config.sim.scenario == "none":
        return
    from sims.scenario import SCENARIOS

    if config.sim.scenario not in SCENARIOS:
        raise ConfigError(config.path, "must be one of "
                          f"{', '.join(map(repr, SCENARIOS))}", key="sim.scenario")


def load(path: str) -> RobotConfig:
    """Read and validate the config file at ``path``."""
    return parse(devices_config.read_toml(path), path)


def load_default() -> RobotConfig:
    """The built-in simulated robot: every device a twin, and its workers."""
    text = resources.files("percept").joinpath(DEFAULT_ROBOT).read_text()
    return parse(tomllib.loads(text), f"<built-in {DEFAULT_ROBOT}>")
