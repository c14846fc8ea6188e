"""A camera twin in a process of its own.

Rendering a camera's frames costs 10-30 ms of CPU each, 25 times a second: in the daemon's
process that would hold its interpreter lock against every other device. A real camera's
work is done in the camera, so the twin gets its own process (started with ``spawn``: no
fork of a process with bus threads), at the daemon's priority by default (``nice`` 0): a
camera does not slow down because the computer is busy, so when the CPU is short the twin
must not be the one that yields, or the daemon would see a camera dropping frames that no
real one drops; processing yields instead (the built-in workers run at nice 10 and 19).
The world and the simulation clock's epoch go to the child, which builds the same
:class:`~sims.video.grabber_twin.GrabberTwin`; fault commands are forwarded through a pipe.

The twin reports ready only once it has rendered a first frame, which builds what every
later frame reuses; :attr:`CameraProcess.ready` is set then, and
:class:`sims.twins.TwinSet` waits for it, so a daemon opens a camera that streams at
once, as a powered-up camera does, instead of timing out on the slow first frame.

A camera that fails to start (its socket path taken, a bad spec) says why through a second
pipe: the daemon logs the error and keeps it in :attr:`CameraProcess.error`, so the device
that cannot open the camera is not left retrying with nothing but "not found" to go on. A
camera process that dies later is reported the same way.

A Ctrl-C at the terminal reaches the whole process group: the child ignores SIGINT and is
stopped by the daemon through its command pipe (:mod:`sims.child_process`).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import threading
import traceback
from typing import Any

from drivers.video.standards import PAL
from sims.child_process import child_closed, ignore_terminal_interrupt, start_child
from sims.serial_twin import SimClock
from sims.video.grabber_twin import CameraSpec, GrabberTwin
from sims.world import World

STOP_TIMEOUT_S = 5.0
log = logging.getLogger(__name__)


def _serve(name: str, path: str, spec: CameraSpec, world: World, start_mono_ns: int,
           seed: int, nice: int, commands: Any, status: Any) -> None:
    ignore_terminal_interrupt()   # the daemon stops us through the pipe
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)
    import cv2

    # one camera, one core's work: OpenCV's worker threads only add hand-offs when the
    # machine's cores are shared by three cameras and the daemon
    cv2.setNumThreads(1)
    parent = os.getppid()
    try:
        twin = GrabberTwin(name, path, spec, world, SimClock(start_mono_ns), seed=seed)
        # the first frame builds the rays, the texture atlas, the compiled painting of the
        # movers and the encoder (~1 s, several seconds while the daemon's other processes
        # start): before the twin reports ready, as a camera that is powered up streams as
        # soon as it is opened
        twin.producer.warm_up()
        twin.producer.fields(0, 0.0, PAL.field_s, twin.device.fmt)
        twin.start()
    except Exception as exc:  # noqa: BLE001 - reported to the daemon, then the child ends
        with contextlib.suppress(OSError):
            status.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        return
    with contextlib.suppress(OSError):
        status.send(("ready", ""))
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
    """The handle the daemon keeps: start, close, and the twin's fault controls."""

    def __init__(self, name: str, path: str, spec: CameraSpec, world: World, clock: SimClock,
                 seed: int = 0, nice: int = 0) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.name = name
        self.path = path
        # pipes, not Queues: no semaphores for the resource tracker to hold
        reader, self._commands = ctx.Pipe(duplex=False)
        self._status, status_writer = ctx.Pipe(duplex=False)
        self._process = ctx.Process(
            target=_serve, name=f"twin-{name}", daemon=True,
            args=(name, path, spec, world, clock.start_mono_ns, seed, nice, reader,
                  status_writer))
        self._reader = reader
        self._status_writer = status_writer
        self.error = ""                   # why the camera failed to start, or died
        self.ready = threading.Event()    # set once it has started, or failed
        self._closing = False
        self._watcher: threading.Thread | None = None

    def start(self) -> None:
        start_child(self._process)
        self._reader.close()          # the child's ends
        self._status_writer.close()
        self._watcher = threading.Thread(target=self._watch, name=f"twin-{self.name}-watch",
                                         daemon=True)
        self._watcher.start()

    def _watch(self) -> None:
        """Wait for the child's start-up report, then for its end; log a failure."""
        try:
            state, text = self._status.recv()
        except (EOFError, OSError):
            state, text = "error", ""
        if state == "ready":
            self.ready.set()
            with contextlib.suppress(EOFError, OSError):
                self._status.recv()           # EOF when the child ends
            if self._closing:
                return
            state, text = "error", ""
        if self._closing:
            return
        self.error = text.split("\n", 1)[0] or "camera process ended"
        log.error("camera twin %s (%s) failed: %s", self.name, self.path, text or self.error)
        self.ready.set()

    def close(self) -> None:
        self._closing = True
        if self._process.pid is None:       # never started
            self._commands.close()
            self._reader.close()
            self._status.close()
            self._status_writer.close()
            return
        with contextlib.suppress(ValueError, OSError):
            self._commands.send(("stop", ()))
        self._process.join(STOP_TIMEOUT_S)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(STOP_TIMEOUT_S)
        self._commands.close()
        if self._watcher is not None:
            self._watcher.join(STOP_TIMEOUT_S)
        self._status.close()
        self._process.close()
        child_closed()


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
