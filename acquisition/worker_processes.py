"""``percept run --workers``: the daemon starts its config's workers as child processes.

Each ``[[worker]]`` runs as ``percept worker NAME`` in its own process (a worker never
blocks the daemon: it has its own interpreter and GIL), connected to the daemon's bus like
any tool. A worker that exits is logged and started again, at most once every
``RESTART_MIN_S``. Children are stopped with SIGTERM when the daemon stops, killed after 5 s.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time

from acquisition.config import Config

log = logging.getLogger("percept.workers")


class WorkerProcesses:
    def __init__(self, config: Config, config_path: str | None, listen: str | None) -> None:
        self.config = config
        self.config_path = config_path
        self.listen = listen
        self.children: dict[str, subprocess.Popen] = {}
        self.started_at: dict[str, float] = {}
        self.restarts: dict[str, int] = {}

    RESTART_MIN_S = 2.0

    def _spawn(self, name: str) -> None:
        argv = [sys.executable, "-m", "acquisition.cli", "worker", name]
        if self.config_path:
            argv += ["--config", self.config_path]
        if self.listen:
            argv += ["--listen", self.listen]
        self.children[name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL)
        self.started_at[name] = time.monotonic()
        log.info("started worker %s, pid %d", name, self.children[name].pid)

    def start(self) -> None:
        for spec in self.config.workers:
            self._spawn(spec.name)

    def poll(self) -> None:
        """Restart workers that exited (called from the daemon's main loop)."""
        for name, child in list(self.children.items()):
            code = child.poll()
            if code is None or time.monotonic() - self.started_at[name] < self.RESTART_MIN_S:
                continue
            self.restarts[name] = self.restarts.get(name, 0) + 1
            log.warning("worker %s exited with %s; restarting (%d)", name, code,
                        self.restarts[name])
            self._spawn(name)

    def stop(self) -> None:
        for child in self.children.values():
            if child.poll() is None:
                child.send_signal(signal.SIGTERM)
        for name, child in self.children.items():
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                log.warning("worker %s did not stop: killing it", name)
                child.kill()
                child.wait()
        self.children.clear()
