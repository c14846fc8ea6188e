"""What the replay tests share: a worker running on a given session, and its counters."""

from __future__ import annotations

import contextlib
import threading

from tests.conftest import free_port, wait_for


def status_answered(session, key) -> bool:
    return any(r.ok is not None for r in session.get(key, timeout=1.0))


def run_on(session, worker, prefix: str):
    """Run ``worker`` on ``session``; returns (worker, stop, thread) once it subscribed (its
    status queryable, declared after its subscribers, answers)."""
    stop = threading.Event()
    thread = threading.Thread(target=worker.run, args=(stop, None, session))
    thread.start()
    wait_for(lambda: status_answered(session, f"{prefix}/processing/{worker.spec.name}/status"),
             20, "the worker to subscribe")
    return worker, stop, thread


def settled(worker) -> bool:
    """Every input the worker received has been handled (or counted as bad)."""
    c = worker.counters
    return c["received"] == c["processed"] + c["undecodable"] + c["errors"]


@contextlib.contextmanager
def live_rig(tmp_path, config, hub_endpoint: str, devices: list, speed_m_s: float, worker):
    """The live half of a replay test: ``worker`` and a recorder of ``<prefix>/**`` (into
    ``tmp_path / "live"``) on one hub session, subscribed before a daemon of ``devices``
    (twins, connected to the hub) starts, so both get every input from the first. Yields
    the recorder; on exit stops the daemon, lets the worker finish its inputs, stops it and
    the recorder (the bag closed) and the hub."""
    from acquisition.config import parse as parse_daemon
    from bus.session import open_session
    from percept.bag.recorder import Recorder
    from percept.robot import robot_daemon

    prefix = config.bus.prefix
    hub = open_session(config.bus)
    _, stop, thread = run_on(hub, worker, prefix)
    recorder = Recorder(hub, tmp_path / "live", [f"{prefix}/**"], prefix)
    recorder.start()
    daemon = robot_daemon(parse_daemon({
        "bus": {"prefix": prefix, "listen": [f"tcp/127.0.0.1:{free_port()}"],
                "connect": [hub_endpoint]},
        "sim": {"link_dir": str(tmp_path / "links"), "speed_m_s": speed_m_s},
        "device": devices}, str(tmp_path / "inline.toml")))
    daemon.start()
    try:
        yield recorder
    finally:
        daemon.shutdown()
        wait_for(lambda: settled(worker), 10, "the worker to finish its inputs")
        stop.set()
        thread.join(timeout=10)
        recorder.stop()
        hub.close()
