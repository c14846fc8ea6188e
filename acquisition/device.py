"""Per-device runtime state: publishers, presence, counters, rate, diagnostics snapshot."""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from acquisition.device_config import DeviceConfig
from acquisition.kind import DeviceKind
from acquisition.miss_counter import MissCounter
from bus import messages
from bus.ros2_node import Ros2Node
from bus.session import Presence, StreamPublisher
from drivers.session import ChannelStats

OUTAGE_S = 0.5   # a gap this long is an outage, not a late batch
FAST_STREAM_S = 0.005

OPENING, CONFIGURING, STREAMING, STALE, BACKOFF, STOPPED = (
    "OPENING", "CONFIGURING", "STREAMING", "STALE", "BACKOFF", "STOPPED")


class RateMeter:
    """Arrivals per second over a sliding window."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_ns = int(window_s * 1e9)
        self._times: collections.deque[int] = collections.deque()
        self._lock = threading.Lock()  # written by a supervisor, read by status threads

    def add(self, mono_ns: int) -> None:
        times = self._times
        with self._lock:
            times.append(mono_ns)
            # _trim, inline: called for every reading (2 000 a second with two CAN encoders)
            oldest = mono_ns - self.window_ns
            while times[0] < oldest:
                times.popleft()

    def _trim(self, now_ns: int) -> None:
        while self._times and now_ns - self._times[0] > self.window_ns:
            self._times.popleft()

    def rate(self, now_ns: int | None = None) -> float:
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        with self._lock:
            self._trim(now_ns)
            if len(self._times) < 2:
                return 0.0
            span = self._times[-1] - self._times[0]
            return (len(self._times) - 1) * 1e9 / span if span > 0 else 0.0


def nominal_hz(kind: DeviceKind, config: DeviceConfig, link_size: int) -> float | None:
    """The kind's nominal rate for the device [Hz]; None when the kind does not say (or
    says something that is not a positive finite number)."""
    value = kind.nominal_hz(config, link_size)
    return float(value) if value is not None and 0 < value < math.inf else None


class DeviceRuntime:
    """Everything the daemon knows about one device while it runs."""

    def __init__(self, config: DeviceConfig, kind: DeviceKind, prefix: str,
                 session: zenoh.Session | None, to_wall_ns: Callable[[int], int],
                 link_size: int = 1, ros2_node: Ros2Node | None = None) -> None:
        self.config = config
        self.kind = kind
        self.name = config.name
        self.key = f"{prefix}/{config.kind}/{config.name}"
        self.to_wall_ns = to_wall_ns
        self.period_s = kind.period_s(config, link_size)
        self.nominal_hz = nominal_hz(kind, config, link_size)
        self.stale_timeout_s = config.stale_timeout_s or max(0.5, 5 * self.period_s)
        # Streams faster than 200 Hz let Zenoh batch (not express): ~8 us less a message, for
        # well under a millisecond of added latency at those rates.
        express = self.period_s >= FAST_STREAM_S
        self.publishers = {} if session is None else {
            stream: StreamPublisher(session, f"{self.key}/{stream}", msgtype, express=express)
            for stream, msgtype in kind.streams(config).items()}
        if ros2_node is not None:     # each stream also on /<namespace>/<device>/<stream>
            for stream, publisher in self.publishers.items():
                publisher.mirror = ros2_node.publisher(
                    ros2_node.config.topic(config.name, stream), publisher.msgtype,
                    express=express)
        self.diagnostics = None if session is None else StreamPublisher(
            session, f"{self.key}/diagnostics", messages.DIAGNOSTIC_ARRAY,
            priority=zenoh.Priority.DATA_LOW, express=False)
        self.presence = None if session is None else Presence(session, self.key)
        self.lock = threading.Lock()
        self.state = OPENING
        self.state_since = time.monotonic()
        self.rate = RateMeter()
        self.published = 0
        self.missed = 0
        self._misses = MissCounter(self.period_s, OUTAGE_S)
        self.reconnects = 0          # times the device streamed again after a loss
        self.ever_streamed = False
        self.streamed_since_open = False
        self.last_error = ""
        self.last_measurement_ns: int | None = None
        self.last_value: Any = None
        self.port = ""
        self.session_stats: Callable[[], ChannelStats] = ChannelStats
        self.listeners: list[Callable[[DeviceRuntime, Any], None]] = []

    def set_state(self, state: str, error: str | None = None) -> bool:
        """Change state; returns True when it changed. Presence follows STREAMING."""
        with self.lock:
            if error:
                self.last_error = error
            changed = state != self.state
            if changed:
                self.state = state
                self.state_since = time.monotonic()
        if changed and self.presence is not None:
            self.presence.set(state == STREAMING)
            for publisher in self.publishers.values():   # the ROS topics' MP tokens too
                if publisher.mirror is not None:
                    publisher.mirror.set_alive(state == STREAMING)
        return changed

    def record(self, value: Any, receive_ns: int) -> None:
        """A measurement arrived: publish its messages and update the counters."""
        with self.lock:
            # Missed = readings the device's period says should have come and did not,
            # across stalls and reconnects too (gaps are measured from the last reading ever
            # received, not from the last reopen); late readings that catch up are not missed.
            self._misses.arrival(receive_ns)
            self.missed = self._misses.missed
            self.last_measurement_ns = receive_ns
            self.last_value = value
            self.rate.add(receive_ns)
        for publication in self.kind.to_publications(self.config, value, self.to_wall_ns):
            publisher = self.publishers.get(publication.stream)
            if publisher is not None:
                publisher.publish(publication.message, publication.stamp_wall_ns)
                self.published += 1
        for listener in self.listeners:
            listener(self, value)

    def age_s(self, now_ns: int | None = None) -> float | None:
        if self.last_measurement_ns is None:
            return None
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        return (now_ns - self.last_measurement_ns) / 1e9

    def snapshot(self) -> dict[str, Any]:
        """The device's state as plain data (status queryable, diagnostics, STATUS=)."""
        stats = self.session_stats()
        age = self.age_s()
        publish_failures = sum(p.failures for p in self.publishers.values())
        return {
            "name": self.name, "kind": self.config.kind, "port": self.port,
            # connected = the port is open (CONFIGURING means open, first measurement pending)
            "state": self.state, "connected": self.state in (STREAMING, STALE, CONFIGURING),
            "rate_hz": round(self.rate.rate(), 3), "expected_rate_hz": round(1 / self.period_s, 3),
            "nominal_hz": None if self.nominal_hz is None else round(self.nominal_hz, 3),
            "frames_good": stats.frames, "frames_bad": stats.bad_frames,
            "junk_bytes": stats.junk_bytes, "timeouts": stats.timeouts,
            "drops": self.missed + publish_failures, "missed": self.missed,
            "publish_failures": publish_failures, "published": self.published,
            "reconnects": self.reconnects, "last_error": self.last_error,
            "age_s": None if age is None else round(age, 3),
            **self._kind_fields(stats),
        }

    def _kind_fields(self, stats: ChannelStats) -> dict[str, Any]:
        """What the kind adds (e.g. a scanner's status byte), plus the session's extras."""
        fields: dict[str, Any] = dict(stats.extra)
        if self.last_value is not None:
            fields.update(self.kind.status_fields(self.config, self.last_value))
        return fields

    def diagnostic_message(self) -> tuple[Any, int]:
        snap = self.snapshot()
        if snap["state"] == STREAMING:
            level, text = messages.DIAG_OK, "streaming"
            expected = snap["expected_rate_hz"]
            if expected and snap["rate_hz"] < 0.5 * expected:
                level, text = messages.DIAG_WARN, f"rate {snap['rate_hz']} Hz, expected {expected}"
        elif snap["state"] == STALE:
            level, text = messages.DIAG_WARN, f"no data for {snap['age_s']} s"
        else:
            level, text = messages.DIAG_ERROR, f"{snap['state'].lower()}: {snap['last_error']}"
        values = [messages.KeyValue(key=k, value=str(v)) for k, v in snap.items()]
        now = self.to_wall_ns(time.monotonic_ns())
        status = messages.DiagnosticStatus(level=level, name=self.key,
                                           message=text, hardware_id=snap["port"], values=values)
        return messages.DiagnosticArray(header=messages.header(now, self.config.frame_id),
                                        status=[status]), now

    def publish_diagnostics(self) -> Any:
        """Publish the device's DiagnosticArray; returns it (None: no session)."""
        if self.diagnostics is None:
            return None
        message, stamp = self.diagnostic_message()
        self.diagnostics.publish(message, stamp)
        return message

    def close(self) -> None:
        if self.presence is not None:
            self.presence.set(False)
        for publisher in self.publishers.values():
            publisher.close()
        if self.diagnostics is not None:
            self.diagnostics.close()
