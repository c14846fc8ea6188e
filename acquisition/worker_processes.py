"""``percept run --workers``: the daemon starts its config's workers as child processes.

Each ``[[worker]]`` runs as ``percept worker NAME`` in its own process (a worker never
blocks the daemon: it has its own interpreter and GIL), connected to the daemon's bus like
any tool. Children are stopped with SIGTERM when the daemon stops, killed after 5 s.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys

from acquisition.config import Config

log = logging.getLogger("percept.workers")


class WorkerProcesses:
    def __init__(self, config: Config, config_path: str | None, listen: str | None) -> None:
        self.config = config
        self.config_path = config_path
        self.listen = listen
        self.children: dict[str, subprocess.Popen] = {}

    def start(self) -> None:
        for spec in self.config.workers:
            argv = [sys.executable, "-m", "acquisition.cli", "worker", spec.name]
            if self.config_path:
                argv += ["--config", self.config_path]
            if self.listen:
                argv += ["--listen", self.listen]
            self.children[spec.name] = subprocess.Popen(argv, stdin=subprocess.DEVNULL)
            log.info("started worker %s (%s), pid %d", spec.name, spec.kind,
                     self.children[spec.name].pid)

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
