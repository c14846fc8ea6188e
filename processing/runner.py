"""Run a processing worker on the bus: ``percept worker NAME``.

A worker connects to the daemon's bus as a Zenoh client, subscribes, computes with the pure
functions in ``processing``, and publishes with the same keys, CDR encoding and attachment
conventions as the daemon (under ``<prefix>/processing/<worker>/...``). Under systemd it
sends ``READY=1`` once subscribed and ``WATCHDOG=1`` while its thread turns.

Workers:

* ``range_filter``: subscribes ``<prefix>/*/*/range`` (sensor_msgs/msg/Range), rejects
  erroneous readings (:mod:`processing.range_filter`) and republishes accepted ones, median
  smoothed, on ``<prefix>/processing/range_filter/<device>/range``.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from acquisition import attachment, messages
from acquisition.bus import StreamPublisher, open_session
from acquisition.config import Config
from acquisition.sdnotify import Notifier
from processing.range_filter import RangeFilter

log = logging.getLogger("percept.worker")


def _device_of(key: str) -> str:
    parts = key.split("/")
    return parts[-2] if len(parts) >= 2 else key


def run_range_filter(config: Config, stop: threading.Event, duration: float | None) -> int:
    prefix = config.bus.prefix
    notifier = Notifier()
    samples: queue.Queue[Any] = queue.Queue(maxsize=1000)
    filters: dict[str, RangeFilter] = {}
    publishers: dict[str, StreamPublisher] = {}
    counts = {"in": 0, "out": 0, "rejected": 0}
    deadline = None if duration is None else time.monotonic() + duration
    with open_session(config.bus, as_tool=True, wait_s=None, stop=stop) as session:
        def enqueue(sample: Any) -> None:
            try:
                samples.put_nowait(sample)
            except queue.Full:
                counts["rejected"] += 1

        subscriber = session.declare_subscriber(f"{prefix}/*/*/range", enqueue)
        notifier.ready("range_filter: subscribed")
        log.info("range_filter: subscribed to %s/*/*/range", prefix)
        try:
            while not stop.is_set():
                if deadline is not None and time.monotonic() > deadline:
                    break
                notifier.watchdog()
                try:
                    sample = samples.get(timeout=0.5)
                except queue.Empty:
                    continue
                key = str(sample.key_expr)
                try:
                    message = messages.deserialize(sample.payload.to_bytes(), messages.RANGE)
                    stamp = attachment.decode(sample.attachment.to_bytes()).time_ns
                except (ValueError, AttributeError, KeyError, IndexError, TypeError):
                    counts["rejected"] += 1
                    continue
                counts["in"] += 1
                device = _device_of(key)
                verdict = filters.setdefault(device, RangeFilter()).update(
                    message.range, message.min_range, message.max_range)
                if not verdict.accepted:
                    continue
                publisher = publishers.get(device)
                if publisher is None:
                    publisher = StreamPublisher(
                        session, f"{prefix}/processing/range_filter/{device}/range",
                        messages.RANGE)
                    publishers[device] = publisher
                publisher.publish(replace(message, range=verdict.median_m), stamp)
                counts["out"] += 1
        finally:
            subscriber.undeclare()
            for publisher in publishers.values():
                publisher.close()
    log.info("range_filter: %(in)d in, %(out)d out, %(rejected)d undecodable", counts)
    return 0


WORKERS: dict[str, Callable[[Config, threading.Event, float | None], int]] = {
    "range_filter": run_range_filter,
}


def run_worker(name: str, config: Config, stop: threading.Event,
               duration: float | None = None) -> int:
    worker = WORKERS.get(name)
    if worker is None:
        log.error("unknown worker %r (known: %s)", name, ", ".join(sorted(WORKERS)))
        return 2
    return worker(config, stop, duration)
