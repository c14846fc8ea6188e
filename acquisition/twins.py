"""Start the twins a config asks for, on one shared simulated world."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import tempfile
import threading
import time
from typing import Any

from acquisition.config import Config, DeviceConfig, SimConfig
from acquisition.errors import ConfigError
from acquisition.registry import TwinContext, TwinHandle, get_kind, links
from sims.scenario import scenario_named
from sims.serial_twin import SimClock
from sims.world import DEFAULT_LOOP, ScriptedPath, World, default_world

log = logging.getLogger("percept.twins")

# the longest the twins that start in the background (camera processes) are waited for [s]
READY_TIMEOUT_S = 30.0


def build_world(sim: SimConfig) -> World:
    """The default room with the robot's speed, the air temperature and the scenario (its
    movers and lights, by name: :data:`sims.scenario.SCENARIOS`) from ``[sim]``. Built once
    per simulated robot; every twin measures in it, the camera twins' processes in a copy
    (pickled: the same movers on the same clock)."""
    room = default_world()
    path = ScriptedPath(DEFAULT_LOOP, speed_m_s=sim.speed_m_s, yaw_rate_rad_s=0.3)
    return World(room.segments, path=path, air_temperature_c=sim.air_temperature_c,
                 reflective=room.reflective, scenario=scenario_named(sim.scenario))


class TwinSet:
    """The running twins of a config, by device name."""

    def __init__(self, config: Config, all_devices: bool = False) -> None:
        self.config = config
        self.all_devices = all_devices
        self.handles: list[TwinHandle] = []
        self.by_device: dict[str, TwinHandle] = {}
        self.world = build_world(config.sim)
        self.clock = SimClock()
        self._own_dir: str | None = None

    def _link_dir(self) -> str:
        if self.config.sim.link_dir:
            os.makedirs(self.config.sim.link_dir, exist_ok=True)
            return self.config.sim.link_dir
        if self._own_dir is None:
            base = os.environ.get("RUNTIME_DIRECTORY") or os.environ.get("XDG_RUNTIME_DIR")
            self._own_dir = tempfile.mkdtemp(prefix="percept-sim-", dir=base or None)
        return self._own_dir

    def start(self, stop: threading.Event | None = None) -> None:
        """Start every twin, then wait for those that start in the background (``stop``
        set: no longer; a Ctrl-C while the camera processes start stops the daemon at
        once)."""
        for (kind_name, _link), devices in links(self.config).items():
            twins = [d for d in devices if d.twin or self.all_devices]
            if not twins:
                continue
            kind = get_kind(kind_name)
            ctx = TwinContext(self.world, self.clock, self._link_dir(), self.config.sim.seed)
            try:
                handle = kind.build_twin(twins, twins[0].params.get("port", ""), ctx)
            except FileExistsError as exc:
                self.close()
                key = "port" if "port" in twins[0].params else "twin"
                raise ConfigError(self.config.path, str(exc), device=twins[0].name,
                                  key=key) from exc
            try:
                handle.twin.start()
            except (OSError, ValueError) as exc:
                handle.close()
                self.close()
                raise ConfigError(self.config.path, f"the twin cannot start: {exc}",
                                  device=twins[0].name, key="twin") from exc
            self.handles.append(handle)
            for name in handle.devices:
                self.by_device[name] = handle
        self._wait_ready(stop or threading.Event())

    def _wait_ready(self, stop: threading.Event) -> None:
        """Wait (at most :data:`READY_TIMEOUT_S` in all) for the twins that start in the
        background (the cameras' processes: :attr:`sims.video.process.CameraProcess.ready`),
        so the daemon opens devices that stream at once, as on a robot whose sensors were
        powered before the daemon started. A twin still starting after that is left to the
        device's reconnects, and logged."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        for handle in self.handles:
            ready = getattr(handle.twin, "ready", None)
            if ready is None:
                continue
            while not ready.wait(min(0.1, max(0.0, deadline - time.monotonic()))):
                if stop.is_set():
                    return
                if time.monotonic() >= deadline:
                    break
            if not ready.is_set():
                log.warning("twin %s still starting after %.0f s", ", ".join(handle.devices),
                            READY_TIMEOUT_S)

    def port_for(self, device: DeviceConfig) -> str | None:
        handle = self.by_device.get(device.name)
        return None if handle is None else handle.port

    def describe(self) -> list[dict[str, Any]]:
        """One entry per twin device: name, kind, port (what ``percept sim`` prints)."""
        out = []
        for device in self.config.devices:
            handle = self.by_device.get(device.name)
            if handle is not None:
                entry: dict[str, Any] = {"name": device.name, "kind": device.kind,
                                         "port": handle.port}
                if device.kind == "srf02":
                    entry["address"] = device.params["address"]
                out.append(entry)
        return out

    def close(self) -> None:
        for handle in self.handles:
            handle.close()
        self.handles.clear()
        if self._own_dir is not None:
            with contextlib.suppress(OSError):
                shutil.rmtree(self._own_dir)
            self._own_dir = None
