"""A camera twin in a process of its own.

Rendering a camera's frames costs 10-30 ms of CPU each, 25 times a second: in the daemon's
process that would hold its interpreter lock against every other device. A real camera's
work is done in the camera, so the twin gets its own process (started with ``spawn``: no
fork of a process with bus threads), at a lower priority (``nice``) so the simulated
hardware yields to the software under test when the CPU is short. The world and the
simulation clock's epoch go to the child, which builds the same
:class:`~sims.video.grabber_twin.GrabberTwin`; fault commands are forwarded through a pipe.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
from typing import Any

from sims.serial_twin import SimClock
from sims.video.grabber_twin import CameraSpec, GrabberTwin
from sims.world import World

STOP_TIMEOUT_S = 5.0
log = logging.getLogger(__name__)


def _serve(name: str, path: str, spec: CameraSpec, world: World, start_mono_ns: int,
           seed: int, nice: int, commands: Any) -> None:
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)
    parent = os.getppid()
    twin = GrabberTwin(name, path, spec, world, SimClock(start_mono_ns), seed=seed)
    twin.start()
    try:
        while os.getppid() == parent:         # the daemon was killed: do not outlive it
            if not commands.poll(1.0):
                continue
            try:
                command, args = commands.recv()
            except EOFError:                  # the daemon's end is gone
                break
            if command == "stop":
                break
            try:
                getattr(twin, command)(*args)
            except Exception:  # noqa: BLE001 - a bad fault request must not kill the camera
                log.exception("camera twin %s: %s%r failed", name, command, args)
    finally:
        twin.close()


class CameraProcess:
    """The handle the daemon keeps: start, close, and the twin's fault controls.

    Spawning starts multiprocessing's resource tracker, a child of the daemon that would
    outlive it by a moment; the last camera to close stops it, so the daemon leaves no
    process behind.
    """

    _open = 0

    def __init__(self, name: str, path: str, spec: CameraSpec, world: World, clock: SimClock,
                 seed: int = 0, nice: int = 5) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.name = name
        self.path = path
        # a pipe, not a Queue: no semaphores for the resource tracker to hold
        reader, self._commands = ctx.Pipe(duplex=False)
        self._process = ctx.Process(
            target=_serve, name=f"twin-{name}", daemon=True,
            args=(name, path, spec, world, clock.start_mono_ns, seed, nice, reader))
        self._reader = reader

    def start(self) -> None:
        self._process.start()
        self._reader.close()          # the child's end
        CameraProcess._open += 1

    def close(self) -> None:
        if self._process.pid is None:       # never started
            self._commands.close()
            self._reader.close()
            return
        with contextlib.suppress(ValueError, OSError):
            self._commands.send(("stop", ()))
        self._process.join(STOP_TIMEOUT_S)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(STOP_TIMEOUT_S)
        self._commands.close()
        self._process.close()
        CameraProcess._open -= 1
        if CameraProcess._open == 0:
            _stop_resource_tracker()


    def _send(self, message: tuple[str, tuple[Any, ...]]) -> None:
        self._commands.send(message)

    # --- faults, as GrabberTwin has them ------------------------------------------------
    def silence(self, seconds: float) -> None:
        self._send(("silence", (seconds,)))

    def unplug(self, replug_after_s: float | None = None) -> None:
        self._send(("unplug", (replug_after_s,)))

    def replug(self) -> None:
        self._send(("replug", ()))

    def fault(self, name: str, request: dict[str, Any]) -> None:
        if name != "noisy":
            raise ValueError(f"unknown fault {name!r} (noisy, silence, unplug, replug)")
        self._send(("fault", (name, dict(request))))


def _stop_resource_tracker() -> None:
    """Stop (and reap) multiprocessing's resource tracker; the next spawn starts another."""
    from multiprocessing import resource_tracker

    stop = getattr(resource_tracker._resource_tracker, "_stop", None)
    if stop is not None:
        with contextlib.suppress(OSError, ChildProcessError):
            stop()

