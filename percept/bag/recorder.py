"""The recorder: bus samples into rosbag2/MCAP bags, from one writer thread.

Zenoh's callback only copies the sample (key, encoding, payload, attachment, receive time
[ns since the epoch]) into a bounded queue (at most ``queue_bytes`` of payload and
``queue_messages`` samples): when it is full the sample is dropped and counted (a recorder
drop), the callback never waits. One thread writes the queue to the bag, in arrival order.

Splitting: with ``max_bytes`` or ``max_duration_s`` the recording is a directory of bags
``OUTDIR/<name>_<n>`` (n from 0, ``<name>`` = OUTDIR's own name; each bag's file is then
``<name>_<n>.mcap``, as rosbag2 names its split files); a new bag starts before the message
that would take the bag's file past ``max_bytes`` (its summary, a few kB, comes on top), or
once its first message was received ``max_duration_s`` ago. Without either, OUTDIR is the bag.

Gaps: per stream, the sequence numbers missing between two recorded messages (a drop on the
bus, or a recorder drop), as inclusive ranges, in ``gaps.json`` beside each bag's
``metadata.yaml``::

    {"missing": 2, "recorder_dropped": 0,
     "topics": {"/sonar_front/range": {"key": "robot/maxbotix/sonar_front/range",
                "type": "sensor_msgs/msg/Range", "messages": 120, "first_seq": 31,
                "last_seq": 152, "missing": 2, "gaps": [[40, 41]], "restarts": 0,
                "recorder_dropped": 0}}}

A sequence number that goes back (a daemon restart starts again from 1) is a restart, not a
gap. A recording that starts mid-stream misses nothing before its first message. The same
counts, without the ranges, are in the bag's ``custom_data`` (``percept.gaps``).
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import shutil
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from bus import attachment, messages
from bus.ros2 import Ros2Config
from percept.bag.topics import bag_topic
from percept.bag.writer import BagError, BagWriter, DiskFull, RawFile

__all__ = ["Recorder", "StreamStats", "format_summary"]

log = logging.getLogger("percept.record")

MAX_GAP_RANGES = 10_000     # per stream and bag; beyond, only counted


@dataclass
class StreamStats:
    """One recorded stream: its counts over the whole recording (``bag_*``: this bag's)."""

    key: str
    topic: str
    msgtype: str
    messages: int = 0
    bytes: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    missing: int = 0
    restarts: int = 0
    recorder_dropped: int = 0
    gid: bytes | None = None
    bag_gaps: list[list[int]] = field(default_factory=list)
    bag_missing: int = 0
    bag_messages: int = 0
    bag_first_seq: int | None = None
    bag_restarts: int = 0
    bag_dropped_at_open: int = 0


class _Bag:
    """One open bag and its streams' connections."""

    def __init__(self, path: Path, open_file: Callable[[Path], Any]) -> None:
        self.path = path
        self.writer = BagWriter(path, open_file)
        self.writer.open()
        self.connections: dict[str, Any] = {}
        self.first_receive_ns: int | None = None
        self.messages = 0


class Recorder:
    """Records ``keyexprs`` of ``session`` into ``outdir`` (a new path) until :meth:`stop`.

    ``prefix``/``ros2`` name the topics (:mod:`percept.bag.topics`). Counters are read by
    other threads for progress: :attr:`messages`, :attr:`bytes`, :attr:`dropped`,
    :attr:`streams`. :attr:`finished` is set when the writer thread ends (after :meth:`stop`,
    or by itself on a full disk: :attr:`error`)."""

    def __init__(self, session: zenoh.Session, outdir: str | Path, keyexprs: Iterable[str],
                 prefix: str, ros2: Ros2Config | None = None, *,
                 max_bytes: int | None = None, max_duration_s: float | None = None,
                 queue_bytes: int = 512 << 20, queue_messages: int = 100_000,
                 min_free_bytes: int = 0, open_file: Callable[[Path], Any] = RawFile) -> None:
        self.session = session
        self.outdir = Path(outdir)
        if self.outdir.exists():
            raise BagError(f"{self.outdir} exists already, not overwriting")
        self.keyexprs = list(keyexprs)
        self.prefix = prefix
        self.ros2 = ros2 or Ros2Config()
        self.split = max_bytes is not None or max_duration_s is not None
        self.max_bytes = max_bytes
        self.max_duration_ns = None if max_duration_s is None else int(max_duration_s * 1e9)
        self.queue_bytes = queue_bytes
        self.queue_messages = queue_messages
        self.min_free_bytes = min_free_bytes
        self.open_file = open_file
        self.streams: dict[str, StreamStats] = {}
        self.skipped: collections.Counter[str] = collections.Counter()   # not CDR of a known type
        self.drops: collections.Counter[str] = collections.Counter()     # recorder drops by key
        self.messages = 0
        self.bytes = 0
        self.dropped = 0
        self.lost = 0                      # handed to the writer, lost to a failed write
        self.bags: list[Path] = []
        self.error: str | None = None
        self.started_ns = 0
        self.finished = threading.Event()
        self._queue: collections.deque[tuple] = collections.deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._stopping = False
        self._subscribers: list[Any] = []
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._bag: _Bag | None = None
        self._topics: set[str] = set()

    # --- Zenoh's side ----------------------------------------------------------------
    def _on_sample(self, sample: Any) -> None:   # on Zenoh's thread: never block
        received = time.time_ns()
        payload = sample.payload.to_bytes()
        att = sample.attachment
        item = (str(sample.key_expr), sample.encoding, payload,
                None if att is None else att.to_bytes(), received)
        with self._cond:
            if (self._queued_bytes + len(payload) > self.queue_bytes
                    or len(self._queue) >= self.queue_messages):
                self.dropped += 1
                self.drops[item[0]] += 1
                return
            self._queue.append(item)
            self._queued_bytes += len(payload)
            self._cond.notify()

    # --- control ---------------------------------------------------------------------
    def start(self) -> None:
        self.started_ns = time.time_ns()
        if self.split:
            self.outdir.mkdir(parents=True)
        self._thread.start()
        # on Zenoh's network thread, not a Python thread per subscriber: samples of several
        # key expressions go in the bag in the order the link delivered them (as a worker
        # queues them), so a replay interleaves them as they came live
        handler = zenoh.handlers.Callback(self._on_sample, indirect=False)
        self._subscribers = [self.session.declare_subscriber(k, handler)
                             for k in self.keyexprs]

    def stop(self) -> None:
        """Stop subscribing, write what is queued, close the bag; idempotent."""
        for subscriber in self._subscribers:
            with contextlib.suppress(zenoh.ZError):
                subscriber.undeclare()
        self._subscribers = []
        with self._cond:
            self._stopping = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join()

    def queued(self) -> int:
        return len(self._queue)

    # --- the writer thread -----------------------------------------------------------
    def _run(self) -> None:
        next_space_check = 0.0
        try:
            while True:
                with self._cond:
                    while not self._queue and not self._stopping:
                        self._cond.wait(0.5)
                    if not self._queue:
                        break
                    batch = list(self._queue)
                    self._queue.clear()
                    self._queued_bytes = 0
                for item in batch:
                    self._write(*item)
                if self.min_free_bytes and time.monotonic() >= next_space_check:
                    next_space_check = time.monotonic() + 1.0
                    free = shutil.disk_usage(self.outdir if self.split else
                                             self.outdir.parent).free
                    if free < self.min_free_bytes:
                        raise DiskFull(f"{free / 1e6:.0f} MB free on the recording's disk, "
                                       f"below the {self.min_free_bytes / 1e6:.0f} MB kept "
                                       "free: stopped")
        except DiskFull as exc:
            self.error = str(exc)
            log.error("%s", exc)
        except Exception as exc:  # noqa: BLE001 - whatever fails, the bag is closed
            self.error = f"{type(exc).__name__}: {exc}"
            log.exception("recorder")
        finally:
            with self._cond:
                self._stopping = True
                self._queue.clear()
                self._queued_bytes = 0
            self._close_bag()
            self.finished.set()

    def _stream(self, key: str, encoding: Any, att: attachment.Attachment | None
                ) -> StreamStats | None:
        stream = self.streams.get(key)
        if stream is None:
            msgtype = messages.msgtype_of(encoding, key)
            if msgtype is None:
                return None
            topic = bag_topic(key, self.prefix, self.ros2)
            if topic in self._topics:          # two keys, one name: keep the key's own
                topic = "/" + key
            self._topics.add(topic)
            stream = self.streams[key] = StreamStats(key, topic, msgtype,
                                                     gid=None if att is None else att.gid)
        return stream

    def _write(self, key: str, encoding: Any, payload: bytes, att_bytes: bytes | None,
               received_ns: int) -> None:
        att = None
        if att_bytes is not None:
            with contextlib.suppress(ValueError):
                att = attachment.decode(att_bytes)
        stream = self._stream(key, encoding, att)
        if stream is None:
            self.skipped[key] += 1
            return
        bag = self._bag_for(len(payload), received_ns)
        if bag.first_receive_ns is None:
            bag.first_receive_ns = received_ns
        connection = bag.connections.get(key)
        if connection is None:
            seq0 = 0 if att is None else att.seq
            connection = bag.connections[key] = bag.writer.add_stream(
                stream.topic, stream.msgtype, key, stream.gid, seq0)
            stream.bag_gaps, stream.bag_missing, stream.bag_messages = [], 0, 0
            stream.bag_first_seq, stream.bag_restarts = (None if att is None else att.seq), 0
            stream.bag_dropped_at_open = self.drops[key]
        seq = 0
        if att is not None:
            seq = att.seq
            self._count_gap(stream, seq)
        bag.messages += 1                 # counted when handed over; lost ones in .lost
        stream.messages += 1
        stream.bag_messages += 1
        stream.bytes += len(payload)
        self.messages += 1
        self.bytes += len(payload)
        try:
            bag.writer.write_message(connection, att.time_ns if att else received_ns,
                                     received_ns, seq, payload)
        except DiskFull:
            self.lost += bag.writer.lost()
            raise

    def _count_gap(self, stream: StreamStats, seq: int) -> None:
        last = stream.last_seq
        if stream.first_seq is None:
            stream.first_seq = seq
        elif last is not None and seq <= last:
            stream.restarts += 1
            stream.bag_restarts += 1
        elif last is not None and seq > last + 1:
            n = seq - last - 1
            stream.missing += n
            stream.bag_missing += n
            if len(stream.bag_gaps) < MAX_GAP_RANGES:
                stream.bag_gaps.append([last + 1, seq - 1])
        stream.last_seq = seq

    def _bag_for(self, size: int, received_ns: int) -> _Bag:
        bag = self._bag
        if bag is not None and self.split and bag.messages:
            full = (self.max_bytes is not None
                    and bag.writer.size() + size + 64 > self.max_bytes)
            old = (self.max_duration_ns is not None and bag.first_receive_ns is not None
                   and received_ns - bag.first_receive_ns >= self.max_duration_ns)
            if full or old:
                self._close_bag()
                bag = None
        if bag is None:
            path = (self.outdir / f"{self.outdir.name}_{len(self.bags)}" if self.split
                    else self.outdir)
            bag = self._bag = _Bag(path, self.open_file)
            self.bags.append(path)
        return bag

    def _close_bag(self) -> None:
        bag, self._bag = self._bag, None
        if bag is None:
            return
        report = self.bag_gaps(bag)
        writer = bag.writer
        writer.set_custom_data("percept.keys", json.dumps(
            {s.topic: s.key for s in self.streams.values() if s.key in bag.connections}))
        writer.set_custom_data("percept.gaps", json.dumps(
            {t: {k: v[k] for k in ("missing", "restarts", "recorder_dropped")}
             for t, v in report["topics"].items()}))
        try:
            writer.close()
        except DiskFull as exc:
            self.error = self.error or str(exc)
            log.error("%s", exc)
        try:
            tmp = bag.path / "gaps.json.tmp"
            tmp.write_text(json.dumps(report, indent=1) + "\n")
            os.replace(tmp, bag.path / "gaps.json")
        except OSError as exc:
            log.error("%s: cannot write gaps.json: %s", bag.path, exc)

    def bag_gaps(self, bag: _Bag) -> dict[str, Any]:
        """The gaps report of ``bag`` (the layout of ``gaps.json``)."""
        topics = {}
        for s in self.streams.values():
            if s.key not in bag.connections:
                continue
            topics[s.topic] = {"key": s.key, "type": s.msgtype, "messages": s.bag_messages,
                               "first_seq": s.bag_first_seq, "last_seq": s.last_seq,
                               "missing": s.bag_missing, "gaps": s.bag_gaps,
                               "restarts": s.bag_restarts,
                               "recorder_dropped": self.drops[s.key] - s.bag_dropped_at_open}
        return {"missing": sum(t["missing"] for t in topics.values()),
                "recorder_dropped": sum(t["recorder_dropped"] for t in topics.values()),
                "topics": topics}


def format_summary(recorder: Recorder, elapsed_s: float, per_topic: bool = False) -> list[str]:
    """The lines printed when a recording stops: totals, drops, each stream with gaps (every
    stream with ``per_topic``)."""
    bags = len(recorder.bags)
    where = recorder.outdir if bags <= 1 else f"{recorder.outdir}/ ({bags} bags)"
    lines = [f"recorded {recorder.messages} messages, {recorder.bytes / 1e6:.1f} MB in "
             f"{elapsed_s:.1f} s to {where}; recorder drops {recorder.dropped}"
             + (f", lost to the disk {recorder.lost}" if recorder.lost else "")]
    missing = sum(s.missing for s in recorder.streams.values())
    lines.append(f"gaps: {missing} messages missing" + (
        f" on {sum(1 for s in recorder.streams.values() if s.missing)} topics"
        if missing else ""))
    for s in sorted(recorder.streams.values(), key=lambda s: s.topic):
        if per_topic or s.missing or s.restarts:
            lines.append(f"  {s.topic}: {s.messages} messages, {s.bytes / 1e6:.2f} MB, "
                         f"missing {s.missing}, restarts {s.restarts}, "
                         f"recorder drops {recorder.drops[s.key]}")
    if recorder.skipped:
        lines.append("not recorded (no CDR of a known type): " + ", ".join(
            f"{k} ({n})" for k, n in sorted(recorder.skipped.items())))
    if recorder.error:
        lines.append(f"stopped early: {recorder.error}")
    return lines
