"""The player: a bag's messages back on the bus, as the recorder received them.

Messages go out in the order they were received (the MCAP file's order, read with the
``mcap`` package: rosbags' reader sorts by log time), at their receive times (the MCAP
publish time; a bag without one: the log time) scaled by ``1 / rate``, on their original
percept keys (channel metadata ``percept_key``; a bag percept did not write: the topic
without its leading slash) with the original CDR bytes, encoding ``application/cdr;<type>``
and attachment: sequence number (as recorded, or 1, 2, ... per key with ``renumber``),
acquisition time (the log time) and source id (``percept_gid``). A message recorded without
an attachment goes without one. With [ros2] enabled each mapped stream is also put on its
rmw_zenoh topic, with a node token (the config's node name) and the topics' MP tokens.

Publishers use congestion control BLOCK: a replay waits for a slow subscriber rather than
drop (a replay is for completeness); :attr:`PlayStats.max_late_s` says how far behind the
timing it fell then.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from bus import attachment, messages
from bus.ros2 import Ros2Config
from bus.ros2_node import REPLAY_QOS, Ros2Node, Ros2Publisher
from percept.bag.topics import ros_topic
from percept.bag.writer import BagError

__all__ = ["Player", "PlayStats", "bag_files"]


def bag_files(path: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag, of a directory of split bags (``<name>_<n>``, in order
    of n), or ``path`` itself when it is one."""
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise BagError(f"{path}: no such bag")
    files = sorted(path.glob("*.mcap"))
    if files:
        return files

    def number(bag: Path) -> tuple[int, str]:
        tail = bag.name.rsplit("_", 1)[-1]
        return (int(tail) if tail.isdigit() else 1 << 62, bag.name)

    for bag in sorted((p for p in path.iterdir() if p.is_dir()), key=number):
        files.extend(sorted(bag.glob("*.mcap")))
    if not files:
        raise BagError(f"{path}: no .mcap file in it or in its subdirectories")
    return files


@dataclass
class PlayStats:
    messages: int = 0
    bytes: int = 0
    passes: int = 0
    max_late_s: float = 0.0


@dataclass
class _Stream:
    key: str
    msgtype: str
    gid: bytes
    first_seq: int
    publisher: Any
    mirror: Ros2Publisher | None = None
    seq: int = 0        # the last sequence number put (recorded, unwrapped; or renumbered)


class Player:
    """Plays ``bag`` (see :func:`bag_files`) on ``session``; only keys matching one of
    ``keyexprs`` (all by default). ``clock()`` [s] and ``wait(seconds)`` (returns True to
    stop) pace it: monotonic time and the stop event's wait unless a test gives others."""

    def __init__(self, session: zenoh.Session, bag: str | Path, *, rate: float = 1.0,
                 loop: bool = False, renumber: bool = False, keyexprs: Iterable[str] = (),
                 prefix: str = "robot", ros2: Ros2Config | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 wait: Callable[[float], bool] | None = None) -> None:
        if not rate > 0:
            raise BagError(f"rate must be > 0, got {rate}")
        self.session = session
        self.files = bag_files(bag)
        self.rate = rate
        self.loop = loop
        self.renumber = renumber
        self.filters = [zenoh.KeyExpr(k) for k in keyexprs]
        self.prefix = prefix
        self.ros2 = ros2 or Ros2Config()
        self.clock = clock
        self._wait = wait
        self.stats = PlayStats()
        self.node: Ros2Node | None = None
        self._ros: dict[str, tuple[Ros2Publisher, list[int]]] = {}
        self._streams: dict[tuple[int, int], _Stream | None] = {}   # (file, channel id)
        self._publishers: dict[str, _Stream] = {}
        self._declare()

    # --- set-up ----------------------------------------------------------------------
    def _reader(self, index: int) -> tuple[Any, Any]:
        from mcap.reader import make_reader

        handle = open(self.files[index], "rb")  # noqa: SIM115 - closed by the caller
        return handle, make_reader(handle)

    def _declare(self) -> None:
        if self.ros2.enabled:
            self.node = Ros2Node(self.session, self.ros2, self.ros2.node)
        for index in range(len(self.files)):
            handle, reader = self._reader(index)
            with handle:
                try:
                    summary = reader.get_summary()
                except Exception as exc:  # noqa: BLE001 - the mcap package's own errors
                    raise BagError(f"{self.files[index]}: unreadable: {exc}") from exc
                if summary is None:
                    raise BagError(f"{self.files[index]}: no summary (an unfinished bag)")
                for cid, channel in summary.channels.items():
                    schema = summary.schemas.get(channel.schema_id)
                    self._streams[index, cid] = self._stream(channel, schema)

    def _stream(self, channel: Any, schema: Any) -> _Stream | None:
        meta = channel.metadata
        key = meta.get("percept_key") or channel.topic.lstrip("/")
        if self.filters and not any(f.intersects(zenoh.KeyExpr(key)) for f in self.filters):
            return None
        stream = self._publishers.get(key)
        if stream is not None:
            return stream
        msgtype = schema.name if schema is not None else ""
        gid_hex = meta.get("percept_gid", "")
        stream = _Stream(key, msgtype,
                         bytes.fromhex(gid_hex) if gid_hex else attachment.gid_for(key),
                         int(meta.get("percept_first_seq") or 0),
                         self.session.declare_publisher(
                             key, encoding=messages.encoding(msgtype),
                             congestion_control=zenoh.CongestionControl.BLOCK,
                             priority=zenoh.Priority.DATA_HIGH, express=True))
        if self.node is not None and msgtype:
            topic = ros_topic(key, self.prefix, self.ros2)
            if topic is not None:
                if topic not in self._ros:
                    mirror = self.node.publisher(topic, msgtype, REPLAY_QOS)
                    mirror.set_alive(True)
                    self._ros[topic] = (mirror, [0])
                stream.mirror = self._ros[topic][0]
        self._publishers[key] = stream
        return stream

    @property
    def keys(self) -> list[str]:
        return sorted(self._publishers)

    def matched(self) -> bool:
        """Whether some subscriber matches one of the keys played, a percept key or (with
        [ros2] on) a ROS topic's."""
        return (any(s.publisher.matching_status.matching for s in self._publishers.values())
                or any(publisher.matching for publisher, _ in self._ros.values()))

    # --- playing ---------------------------------------------------------------------
    def _messages(self) -> Iterator[tuple[_Stream, Any]]:
        for index in range(len(self.files)):
            handle, reader = self._reader(index)
            with handle:
                for _schema, channel, message in reader.iter_messages(log_time_order=False):
                    stream = self._streams.get((index, channel.id))
                    if stream is not None:
                        yield stream, message

    def run(self, stop: Any = None) -> PlayStats:
        """Play to the end (``loop``: until stopped); ``stop`` a threading.Event or None."""
        wait = self._wait or (stop.wait if stop is not None else
                              (lambda s: bool(time.sleep(s))))
        stopped = (lambda: stop.is_set()) if stop is not None else (lambda: False)
        counters = {key: 0 for key in self._publishers}
        while not stopped():
            first: int | None = None
            start = self.clock()
            for stream in self._publishers.values():
                stream.seq = 0
            for stream, message in self._messages():
                at = message.publish_time or message.log_time
                if first is None:
                    first = at
                due = start + max(0, at - first) / 1e9 / self.rate
                delay = due - self.clock()
                if delay > 0 and wait(delay):
                    return self.stats
                if stopped():
                    return self.stats
                self.stats.max_late_s = max(self.stats.max_late_s, -delay)
                if self.renumber:
                    counters[stream.key] += 1
                    seq = counters[stream.key]
                else:
                    seq = self._unwrap(stream, message.sequence)
                self._put(stream, message, seq)
            self.stats.passes += 1
            if not self.loop or first is None:
                break
        return self.stats

    @staticmethod
    def _unwrap(stream: _Stream, sequence: int) -> int:
        """The full sequence number of a 32-bit MCAP ``sequence`` (0: none)."""
        if sequence == 0:
            return 0
        last = stream.seq or stream.first_seq
        seq = (last & ~0xFFFFFFFF) | sequence
        if seq < last - (1 << 31):
            seq += 1 << 32
        stream.seq = seq
        return seq

    def _put(self, stream: _Stream, message: Any, seq: int) -> None:
        data = message.data
        recorded = message.sequence != 0
        att = (attachment.encode(seq, message.log_time, stream.gid)
               if recorded or self.renumber else None)
        try:
            stream.publisher.put(data, attachment=att)
        except zenoh.ZError as exc:
            raise BagError(f"cannot put on {stream.key}: {exc}") from exc
        if stream.mirror is not None:
            mirror, count = self._ros[stream.mirror.topic]
            if mirror.topic == "/diagnostics":      # one topic for every device's diagnostics
                count[0] += 1
                mirror.put(data, count[0], message.log_time)
            else:
                mirror.put(data, seq, message.log_time)
        self.stats.messages += 1
        self.stats.bytes += len(data)

    def close(self) -> None:
        for stream in self._publishers.values():
            with contextlib.suppress(zenoh.ZError):
                stream.publisher.undeclare()
        if self.node is not None:
            self.node.close()
