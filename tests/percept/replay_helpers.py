"""What the replay tests share: a worker running on a given session, and its counters."""

from __future__ import annotations

import threading

from tests.conftest import wait_for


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
