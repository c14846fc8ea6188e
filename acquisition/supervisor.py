"""The device supervisor: one thread per transport, running its session's state machine.

    OPENING -> CONFIGURING -> STREAMING <-> STALE
        ^                        |            | (stale longer than reopen_after_s)
        +------ BACKOFF <--------+------------+  (transport or protocol error)

Open failures (absent device, permission, no answer) and errors while streaming close the
session and retry after an exponential back-off (``reconnect_min_s`` doubling up to
``reconnect_max_s``), so a device absent at start is retried, not fatal, and a failing
device never stops the others. The thread checks in (``heartbeat``) at least every 0.5 s;
the daemon only pings the systemd watchdog while every supervisor does.

Warnings go through a :class:`~acquisition.log_limiter.RepeatLimiter` keyed by (link, cause):
a device that keeps failing the same way is reported once, then with a count every 30 s.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence

from acquisition.device import (
    BACKOFF,
    CONFIGURING,
    OPENING,
    STALE,
    STOPPED,
    STREAMING,
    DeviceRuntime,
)
from acquisition.log_limiter import RepeatLimiter, cause_of
from acquisition.threads import name_native_thread
from drivers.errors import DriverError, PerceptError
from drivers.session import Session

log = logging.getLogger("percept.supervisor")


class LinkSupervisor(threading.Thread):
    """Runs one session (one transport) and the devices behind it."""

    def __init__(self, name: str, port: str, make_session: Callable[[], Session],
                 devices: Sequence[DeviceRuntime], stop: threading.Event,
                 warnings: RepeatLimiter | None = None) -> None:
        super().__init__(name=f"supervisor-{name}", daemon=True)
        self.link_name = name
        self.port = port
        self.make_session = make_session
        self.devices = {d.name: d for d in devices}
        self.stop_event = stop
        self.warnings = warnings or RepeatLimiter()
        first = devices[0].config
        self.backoff_min = first.reconnect_min_s
        self.backoff_max = max(first.reconnect_max_s, first.reconnect_min_s)
        self.reopen_after_s = first.reopen_after_s
        self.heartbeat = time.monotonic()
        self.attempts = 0
        self.session: Session | None = None
        self._backoff = self.backoff_min
        for device in devices:
            device.port = port

    def _touch(self) -> None:
        self.heartbeat = time.monotonic()

    def _set_all(self, state: str, error: str | None = None) -> None:
        for device in self.devices.values():
            device.set_state(state, error)

    def _wait(self, seconds: float) -> bool:
        """Wait, checking in every 0.5 s; True if asked to stop."""
        deadline = time.monotonic() + seconds
        while True:
            self.heartbeat = time.monotonic()
            remaining = deadline - self.heartbeat
            if remaining <= 0:
                return self.stop_event.is_set()
            if self.stop_event.wait(min(0.5, remaining)):
                return True

    def run(self) -> None:
        # top -H shows the device (the link when it has several): "lidar_front", not python
        name_native_thread(next(iter(self.devices)) if len(self.devices) == 1
                           else self.link_name)
        try:
            session = self.make_session()
        except PerceptError as exc:
            log.error("%s: cannot build the session: %s", self.link_name, exc)
            self._set_all(STOPPED, f"cannot build the session: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - named as unexpected, the others run on
            log.error("%s: cannot build the session: unexpected %s", self.link_name,
                      type(exc).__name__, exc_info=True)
            self._set_all(STOPPED, f"cannot build the session: internal error: {exc!r}")
            return
        self.session = session
        # long start-ups (a booting scanner, a 7 s config write) still check in
        session.progress = self._touch
        for name, device in self.devices.items():
            device.session_stats = lambda n=name: session.stats(n)
        while not self.stop_event.is_set():
            self._run_once(session)
        session.close()
        self._set_all(STOPPED)

    def _run_once(self, session: Session) -> None:
        self._set_all(OPENING)
        self.attempts += 1
        try:
            session.open()   # opens the port and configures the devices
        except (PerceptError, OSError) as exc:   # ours, or the operating system's
            session.close()
            self._fail(f"open: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - a driver bug must not kill the thread
            self.warnings.log(log, logging.ERROR, (self.link_name, "open", cause_of(repr(exc))),
                              "%s: unexpected error while opening", self.link_name,
                              exc_info=True)
            session.close()
            self._fail(f"open: internal error: {exc!r}")
            return
        self._set_all(CONFIGURING)   # port open, waiting for the first measurement
        opened = time.monotonic_ns()
        for device in self.devices.values():
            device.last_measurement_ns = None
            device.streamed_since_open = False
        try:
            self._stream(session, opened)
        except (PerceptError, OSError) as exc:
            session.close()
            self._fail(str(exc))
            return
        except Exception as exc:  # noqa: BLE001 - log, drop presence, back off, retry
            self.warnings.log(log, logging.ERROR, (self.link_name, "stream", cause_of(repr(exc))),
                              "%s: unexpected error while streaming", self.link_name,
                              exc_info=True)
            session.close()
            self._fail(f"internal error: {exc!r}")
            return
        session.close()

    def _fail(self, error: str) -> None:
        self.warnings.warning(log, (self.link_name, cause_of(error)),
                              "%s: %s; retrying in %.1f s", self.link_name, error, self._backoff)
        self._set_all(BACKOFF, error)
        if self._wait(self._backoff):
            return
        self._backoff = min(self._backoff * 2, self.backoff_max)

    def _stream(self, session: Session, opened_ns: int) -> None:
        while not self.stop_event.is_set():
            self.heartbeat = time.monotonic()
            for measurement in session.poll():
                device = self.devices.get(measurement.channel)
                if device is None:
                    continue
                receive_ns = measurement.value.receive_mono_ns or time.monotonic_ns()
                if not device.streamed_since_open:
                    device.streamed_since_open = True
                    if device.ever_streamed:
                        device.reconnects += 1   # back after a loss: a real reconnect
                    device.ever_streamed = True
                if device.state != STREAMING:
                    device.set_state(STREAMING)
                device.record(measurement.value, receive_ns)
                self._backoff = self.backoff_min
            now = time.monotonic_ns()
            all_stale_for = None
            for device in self.devices.values():
                last = device.last_measurement_ns or opened_ns
                silent_s = (now - last) / 1e9
                if silent_s > device.stale_timeout_s:
                    if device.state == STREAMING:
                        device.set_state(STALE, f"no data for {silent_s:.1f} s")
                    elif device.state == CONFIGURING:
                        device.set_state(STALE, "no data since open")
                    stale_for = silent_s - device.stale_timeout_s
                    all_stale_for = stale_for if all_stale_for is None else min(all_stale_for,
                                                                                stale_for)
                else:
                    all_stale_for = -1.0
            if all_stale_for is not None and all_stale_for > self.reopen_after_s:
                raise DriverError(f"silent for {all_stale_for + self.reopen_after_s:.1f} s "
                                  "after going stale: reopening")
