"""Shared test helpers: free ports, waiting on conditions with deadlines, a clock the tests move."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable

import pytest

from acquisition.threads import prompt_thread_handoff


def pytest_configure(config: pytest.Config) -> None:
    """Tests run sessions and twins in one process, as the daemon does: with its hand-off."""
    prompt_thread_handoff()


@pytest.fixture(autouse=True)
def _root_logging_restored():
    """A command under test installs its console handler on the root logger, bound to the
    test's captured stderr (acquisition.console.setup_logging): put the root logger back
    afterwards, so a thread still logging after its test does not write to a closed
    capture."""
    root = logging.getLogger()
    before, level = set(root.handlers), root.level
    yield
    for handler in root.handlers[:]:       # pytest's own capture handlers come and go per phase
        if type(handler) is logging.StreamHandler and handler not in before:
            root.removeHandler(handler)
    root.setLevel(level)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for(condition: Callable[[], object], timeout: float, what: str = "condition") -> object:
    """Wait until ``condition()`` is truthy; fail the test after ``timeout`` seconds."""
    tick = threading.Event()
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        tick.wait(0.02)


class SharedClock:
    """CLOCK_MONOTONIC [ns] as a session and the twins behind it all see it, moved only by
    :meth:`sleep` (given to the session as its wait): a wait runs each twin (``run_until``)
    up to the instant it ends, so the twins are never late, and a wake-up is late only when
    the test makes it so. Nothing depends on how busy the machine is."""

    def __init__(self) -> None:
        self.now_ns = time.monotonic_ns()
        self.twins: list = []

    def __call__(self) -> int:
        return self.now_ns

    def sleep(self, seconds: float) -> None:
        until = self.now_ns + round(seconds * 1e9)
        for twin in self.twins:
            twin.run_until(until)
        self.now_ns = max(self.now_ns, until)


@pytest.fixture
def port_number() -> int:
    return free_port()
