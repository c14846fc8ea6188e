"""The composition root: config -> twins -> bus -> supervisors, and the main loop.

The main loop turns twice a second: it tells systemd ``READY=1`` once every device streams or
has failed its first attempt (an absent device does not hold start-up hostage; at the latest
``READY_TIMEOUT_S`` after the devices' supervisors started, since the twins' start-up before
them can take that long on its own), a one-line ``STATUS=``, and ``WATCHDOG=1`` only while healthy:
every supervisor thread checked in within ``HEARTBEAT_LIMIT_S`` and the Zenoh session is open.
Diagnostics go out once a second per device, and at once when a device changes state.

On the console: a ``ready`` line at that moment, then every ``SUMMARY_PERIOD_S`` one summary
line (devices up, the device furthest below its nominal rate, frames and drops in the
interval: :func:`summary_line`), so a running daemon is never silent; repeated warnings are
counted, not repeated (:mod:`acquisition.log_limiter`). ``run(duration_s)`` counts from the
ready moment, so a timed run streams for its whole duration.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import zenoh

from acquisition.device import BACKOFF, STOPPED, STREAMING, DeviceRuntime
from acquisition.device_config import Config, DeviceConfig
from acquisition.kind import SessionContext
from acquisition.log_limiter import RepeatLimiter
from acquisition.registry import get_kind, links
from acquisition.supervisor import LinkSupervisor
from acquisition.threads import prompt_thread_handoff
from bus import messages
from bus.errors import ConfigError
from bus.ros2 import DIAGNOSTICS_TOPIC, input_key
from bus.ros2_graph import Ros2Graph
from bus.ros2_node import Ros2Node
from bus.sdnotify import Notifier
from bus.session import JsonQueryable, open_session
from drivers.clock import WallClockMap

log = logging.getLogger("percept.daemon")

HEARTBEAT_LIMIT_S = 3.0
READY_TIMEOUT_S = 10.0
SUMMARY_PERIOD_S = 30.0
TICK_S = 0.5


class TemperatureFeed:
    """Latest air temperature for a device: configured value until a sample arrives."""

    def __init__(self, default_c: float) -> None:
        self.value = default_c
        self.samples = 0

    def __call__(self) -> float:
        return self.value

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            message = messages.deserialize(sample.payload.to_bytes(), messages.TEMPERATURE)
        except Exception:  # untrusted payload: ignore what does not decode
            return
        if -100.0 < message.temperature < 100.0:
            self.value = float(message.temperature)
            self.samples += 1


def _up(snapshots: Iterable[dict[str, Any]]) -> tuple[int, int, list[str]]:
    snaps = list(snapshots)
    down = [s["name"] for s in snaps if s["state"] != STREAMING]
    return len(snaps) - len(down), len(snaps), down


def _names(names: list[str], most: int = 3) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most
                                      else "")


def up_text(snapshots: Iterable[dict[str, Any]]) -> str:
    """``17/17 devices up``, or ``15/17 devices up (down: camera_left BACKOFF, ...)``."""
    snaps = list(snapshots)
    up, total, down = _up(snaps)
    text = f"{up}/{total} devices up"
    if down:
        states = {s["name"]: s["state"] for s in snaps}
        text += f" (down: {_names([f'{n} {states[n]}' for n in down])})"
    return text


def slowest(snapshots: Iterable[dict[str, Any]]) -> dict[str, Any] | None:
    """The streaming device whose measured rate is the smallest fraction of its nominal one
    (devices down are named as such; devices without a nominal rate are left out); None
    when there is none."""
    rated = [s for s in snapshots if s.get("nominal_hz") and s["state"] == STREAMING]
    return min(rated, key=lambda s: (s["rate_hz"] / s["nominal_hz"], s["name"]), default=None)


def summary_line(snapshots: Iterable[dict[str, Any]], previous: dict[str, tuple[int, int]],
                 interval_s: float) -> str:
    """The periodic console line, e.g. ``17/17 devices up; slowest sonar_rear_left 5.1 of
    6.3 Hz; last 30 s: 41234 frames, 3 dropped``. ``previous``: each device's (frames_good,
    drops) at the start of the interval (a device missing from it counts from 0)."""
    snaps = list(snapshots)
    parts = [up_text(snaps)]
    low = slowest(snaps)
    if low is not None:
        parts.append(f"slowest {low['name']} {low['rate_hz']:.1f} of {low['nominal_hz']:.1f} Hz")
    frames = drops = 0
    for snap in snaps:
        before_frames, before_drops = previous.get(snap["name"], (0, 0))
        frames += max(0, snap["frames_good"] - before_frames)
        drops += max(0, snap["drops"] - before_drops)
    parts.append(f"last {interval_s:.0f} s: {frames} frames, {drops} dropped")
    return "; ".join(parts)


class TwinSupply(Protocol):
    """The simulator the daemon is handed when a device is a twin (a
    :class:`sims.twins.TwinSet`, built by :mod:`percept.robot`; the daemon never imports
    sims)."""

    def start(self, stop: threading.Event) -> None:
        """Start every twin (return early once ``stop`` is set)."""

    def port_for(self, device: DeviceConfig) -> str | None:
        """The port the twin of ``device`` serves (None: not a twin)."""

    def on_bus(self, session: Any, prefix: str, to_wall_ns: Callable[[int], int],
               stop: threading.Event) -> None:
        """The daemon's bus is open: publish the simulation's own streams until ``stop``."""

    def off_bus(self) -> None:
        """The bus is about to close: stop publishing on it."""

    def close(self) -> None:
        """Stop every twin."""


class Daemon:
    """One run of the acquisition daemon for one config.

    ``monotonic`` and ``wait`` (seconds -> True when stopped) are the main loop's clock and
    sleep: tests drive the loop with fake ones."""

    def __init__(self, config: Config, notifier: Notifier | None = None,
                 monotonic: Callable[[], float] = time.monotonic,
                 wait: Callable[[float], bool] | None = None,
                 twins: TwinSupply | None = None) -> None:
        self.config = config
        self.notifier = notifier or Notifier()
        self.stop_event = threading.Event()
        self.reload_requested = threading.Event()
        self.clock = WallClockMap()
        wanted = [d.name for d in config.devices if d.twin]
        if wanted and twins is None:
            raise ConfigError(config.path, "a twin, but the daemon was given no simulator "
                              "(percept.robot.robot_daemon builds one)", device=wanted[0],
                              key="twin")
        self.twins = twins
        self.session: zenoh.Session | None = None
        self.ros2: Ros2Node | None = None     # [ros2] enabled: the daemon's ROS 2 node
        self._ros_diagnostics: Any = None     # its /diagnostics topic
        self._ros_diagnostics_seq = 0
        self.ros2_graph: Ros2Graph | None = None   # the ROS 2 graph's tokens, for status
        self.devices: dict[str, DeviceRuntime] = {}
        self.supervisors: list[LinkSupervisor] = []
        self.temperatures: dict[str, TemperatureFeed] = {}
        self._subscribers: list[Any] = []
        self._queryables: list[JsonQueryable] = []
        self._diag_thread: threading.Thread | None = None
        self.monotonic = monotonic
        self.wait = wait or self.stop_event.wait
        self._ready_sent = False
        self.started_at = monotonic()
        self.opened_at: float | None = None   # when the supervisors started (monotonic)
        self.ready_at: float | None = None   # when READY=1 went out (monotonic)
        self.warnings = RepeatLimiter(clock=monotonic)   # repeated warnings, counted
        self._summary_start: float | None = None   # the summary interval's start
        self._summary_from: dict[str, tuple[int, int]] = {}
        self.tick_hooks: list[Any] = []   # called from the main loop (e.g. worker restarts)

    # --- start-up -------------------------------------------------------------------
    def start(self) -> None:
        prompt_thread_handoff()
        if self.twins is not None:
            self.twins.start(self.stop_event)
        self.session = open_session(self.config.bus)
        prefix = self.config.bus.prefix
        ros2 = self.config.bus.ros2
        if ros2.enabled:
            self.ros2 = Ros2Node(self.session, ros2, ros2.node)
            self._ros_diagnostics = self.ros2.publisher(
                DIAGNOSTICS_TOPIC, messages.DIAGNOSTIC_ARRAY, priority=zenoh.Priority.DATA_LOW,
                express=False)
            self._ros_diagnostics.set_alive(True)
            self.ros2_graph = Ros2Graph(self.session, ros2.domain_id)
        for device in self.config.devices:
            # sonars: air temperature (speed of sound); PSDs: sensor temperature (dark current)
            feed = TemperatureFeed(device.params.get(
                "air_temperature_c", device.params.get("temperature_c", 20.0)))
            self.temperatures[device.name] = feed
            key = input_key(get_kind(device.kind).temperature_key(device),
                            self.config.bus.ros2.domain_id)   # "ros2:/topic" too
            if key:
                self._subscribers.append(self.session.declare_subscriber(key, feed.on_sample))
        for (kind_name, link), configs in links(self.config).items():
            kind = get_kind(kind_name)
            twin_port = self.twins.port_for(configs[0]) if self.twins is not None else None
            port = twin_port or configs[0].params.get("port", "")
            runtimes = [DeviceRuntime(c, kind, prefix, self.session, self.clock.to_wall_ns,
                                      len(configs), self.ros2) for c in configs]
            for runtime in runtimes:
                self.devices[runtime.name] = runtime
            ctx = SessionContext(temperature_c=self.temperatures.__getitem__,
                                 stop=self.stop_event)

            def make_session(kind=kind, configs=configs, port=port, ctx=ctx):  # noqa: ANN001
                return kind.build_session(configs, port, ctx)

            self.supervisors.append(LinkSupervisor(f"{kind_name}:{link}", port, make_session,
                                                   runtimes, self.stop_event, self.warnings))
        self._queryables.append(JsonQueryable(self.session, f"{prefix}/daemon/status",
                                              self.status))
        self._queryables.append(JsonQueryable(self.session, f"{prefix}/daemon/config",
                                              self.effective_config))
        for supervisor in self.supervisors:
            supervisor.start()
        self.opened_at = self.monotonic()
        self._diag_thread = threading.Thread(target=self._diagnostics_loop, name="diagnostics",
                                             daemon=True)
        self._diag_thread.start()
        if self.twins is not None:
            self.twins.on_bus(self.session, prefix, self.clock.to_wall_ns, self.stop_event)
        log.info("started %d devices on %d links; bus %s listen %s", len(self.devices),
                 len(self.supervisors), prefix, ", ".join(self.config.bus.listen))

    # --- views ----------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        return {"prefix": self.config.bus.prefix,
                "uptime_s": round(self.monotonic() - self.started_at, 3),
                "healthy": self.healthy(),
                "devices": [d.snapshot() for d in self.devices.values()],
                **({} if self.ros2 is None else {"ros2": self.ros2_status()})}

    def ros2_status(self) -> dict[str, Any]:
        """The daemon's ROS 2 node, its topics (alive: the device streams) and, per topic,
        the ROS nodes subscribing to it (their ``MS`` tokens)."""
        assert self.ros2 is not None
        cfg = self.ros2.config
        subscribers = {} if self.ros2_graph is None else self.ros2_graph.subscribers()
        topics = [{"topic": p.topic, "type": p.msgtype, "alive": p.alive,
                   "subscribers": subscribers.get(p.topic, [])}
                  for p in self.ros2.publishers]
        return {"domain_id": cfg.domain_id, "namespace": cfg.namespace, "node": self.ros2.name,
                "zid": self.ros2.zid, "topics": topics}

    def effective_config(self) -> dict[str, Any]:
        bus = self.config.bus
        return {"path": self.config.path,
                "bus": {"prefix": bus.prefix, "mode": bus.mode, "listen": list(bus.listen),
                        "connect": list(bus.connect)},
                "devices": [{"name": d.name, "kind": d.kind, "twin": d.twin,
                             "port": self.devices[d.name].port, **dict(d.params)}
                            for d in self.config.devices]}

    def status_line(self) -> str:
        parts = []
        for device in self.devices.values():
            if device.state == STREAMING:
                parts.append(f"{device.name} ok {device.rate.rate():.1f}Hz")
            else:
                parts.append(f"{device.name} {device.state}")
        up = sum(d.state == STREAMING for d in self.devices.values())
        return f"{up}/{len(self.devices)} up | " + " | ".join(parts)

    def healthy(self) -> bool:
        now = time.monotonic()
        threads_ok = all(s.is_alive() and now - s.heartbeat < HEARTBEAT_LIMIT_S
                         for s in self.supervisors)
        diag_ok = self._diag_thread is not None and self._diag_thread.is_alive()
        return threads_ok and diag_ok and self.session is not None and not self.session.is_closed()

    # --- loops ----------------------------------------------------------------------
    def _diagnostics_loop(self) -> None:
        states = {name: d.state for name, d in self.devices.items()}
        next_tick = time.monotonic()
        while not self.stop_event.wait(0.1):
            now = time.monotonic()
            due = now >= next_tick
            arrays = []
            for name, device in self.devices.items():
                if due or device.state != states[name]:
                    states[name] = device.state
                    try:
                        arrays.append(device.publish_diagnostics())
                    except Exception:  # noqa: BLE001 - diagnostics must never stop the daemon
                        log.exception("diagnostics for %s", name)
            if arrays and self._ros_diagnostics is not None:
                self._publish_ros_diagnostics([a for a in arrays if a is not None])
            if due:
                next_tick += 1.0
                if next_tick < now:
                    next_tick = now + 1.0

    def _publish_ros_diagnostics(self, arrays: list[Any]) -> None:
        """The devices' statuses of this round in one DiagnosticArray on ``/diagnostics``,
        as a ROS node's diagnostic updater publishes them (rqt_robot_monitor reads it)."""
        if not arrays:
            return
        statuses = [status for array in arrays for status in array.status]
        stamp = self.clock.to_wall_ns(time.monotonic_ns())
        message = messages.DiagnosticArray(header=messages.header(stamp, ""), status=statuses)
        self._ros_diagnostics_seq += 1
        self._ros_diagnostics.put(messages.serialize(message, messages.DIAGNOSTIC_ARRAY),
                                  self._ros_diagnostics_seq, stamp)

    def run(self, duration_s: float | None = None, deadline: float | None = None) -> None:
        """Turn the main loop until stopped or a reload is requested; with ``duration_s``,
        until that long after the ready moment (READY=1: every device up, or the ready
        timeout), so start-up does not count; with ``deadline`` (monotonic), until then."""
        while not self.stop_event.is_set() and not self.reload_requested.is_set():
            if duration_s is not None and self.ready_at is not None:
                end = self.ready_at + duration_s
                deadline = end if deadline is None else min(deadline, end)
                duration_s = None
            if deadline is not None and self.monotonic() >= deadline:
                break
            self._tick()
            pause = TICK_S if deadline is None else max(0.0, min(TICK_S,
                                                                 deadline - self.monotonic()))
            self.wait(pause)

    def _tick(self) -> None:
        for hook in self.tick_hooks:
            hook()
        now = self.monotonic()
        line = self.status_line()
        if not self._ready_sent:
            # Up = streaming, or the first attempt failed (absent devices are retried later).
            settled = all(d.state in (STREAMING, BACKOFF, STOPPED) for d in self.devices.values())
            opened = self.started_at if self.opened_at is None else self.opened_at
            if settled or now - opened > READY_TIMEOUT_S:
                self._ready_sent = True
                self.ready_at = now
                self.notifier.ready(line)
                snaps = [d.snapshot() for d in self.devices.values()]
                log.info("ready after %.1f s: %s", now - self.started_at, up_text(snaps))
                self._start_summary(now, snaps)
        else:
            self.notifier.status(line)
            self.summarise(now)
        self.warnings.flush()
        if self.healthy():
            self.notifier.watchdog()

    def _start_summary(self, now: float, snaps: list[dict[str, Any]]) -> None:
        self._summary_start = now
        self._summary_from = {s["name"]: (s["frames_good"], s["drops"]) for s in snaps}

    def summarise(self, now: float) -> str | None:
        """Log the summary line when ``SUMMARY_PERIOD_S`` has passed since the last one (or
        the ready line); returns it (None when not due)."""
        start = self._summary_start
        if start is None or now - start < SUMMARY_PERIOD_S:
            return None
        snaps = [d.snapshot() for d in self.devices.values()]
        line = summary_line(snaps, self._summary_from, now - start)
        log.info("%s", line)
        self._start_summary(now, snaps)
        return line

    # --- shutdown -------------------------------------------------------------------
    def shutdown(self) -> None:
        self.stop_event.set()
        for supervisor in self.supervisors:
            supervisor.join(timeout=3.0)
        if self._diag_thread is not None:
            self._diag_thread.join(timeout=2.0)
        if self.twins is not None:
            self.twins.off_bus()
        for queryable in self._queryables:
            queryable.close()
        for subscriber in self._subscribers:
            subscriber.undeclare()
        for device in self.devices.values():
            device.close()
        if self.ros2_graph is not None:
            self.ros2_graph.close()
        if self.ros2 is not None:
            self.ros2.close()
        if self.session is not None:
            self.session.close()
        if self.twins is not None:
            self.twins.close()
        log.info("stopped")
