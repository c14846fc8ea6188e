"""``percept hz KEYEXPR``: per key, the rate samples arrive at, like ``ros2 topic hz``.

Every second one line per key: average rate [Hz] over the last ``--window`` arrivals,
min/max/std of the period between arrivals [s], samples received and samples missing
(gaps in the attachments' sequence numbers: dropped by a queue or the network, or never
received). Times are this process's receive times (CLOCK_MONOTONIC), as ``ros2 topic hz``.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import threading
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from bus.errors import BusError

DEFAULT_WINDOW = 10000


@dataclass(frozen=True)
class Rates:
    """One key's figures: rate [Hz], periods [s], counts."""

    key: str
    rate_hz: float
    min_s: float
    max_s: float
    std_s: float
    window: int
    samples: int
    missing: int


class SeqTracker:
    """Gaps in one stream's sequence numbers (from 1, +1 per sample)."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.missing = 0
        self.restarts = 0

    def offer(self, seq: int) -> int:
        """Record ``seq``; returns how many samples are missing just before it (0: none)."""
        last, self.last = self.last, seq
        if last is None:
            return 0
        if seq <= last:          # a publisher restarted (sequence from 1 again) or reordered
            self.restarts += 1
            return 0
        gap = seq - last - 1
        self.missing += gap
        return gap


class StreamStats:
    """Arrival times [ns] and sequence gaps of one key, over a window of arrivals."""

    def __init__(self, key: str, window: int = DEFAULT_WINDOW) -> None:
        self.key = key
        self.arrivals: collections.deque[int] = collections.deque(maxlen=max(2, window))
        self.samples = 0
        self.seq = SeqTracker()
        self.gid: bytes | None = None
        self.msgtype: str = ""

    def add(self, receive_ns: int, seq: int | None = None) -> int:
        """One sample received at ``receive_ns``; returns the gap before it (missing count)."""
        self.samples += 1
        self.arrivals.append(receive_ns)
        return 0 if seq is None else self.seq.offer(seq)

    def rates(self) -> Rates:
        """Figures over the window (NaN where fewer than two arrivals)."""
        times = list(self.arrivals)
        periods = [(b - a) / 1e9 for a, b in zip(times, times[1:], strict=False)]
        if not periods:
            nan = math.nan
            return Rates(self.key, nan, nan, nan, nan, len(times), self.samples,
                         self.seq.missing)
        mean = sum(periods) / len(periods)
        std = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
        rate = 1.0 / mean if mean > 0 else math.inf
        return Rates(self.key, rate, min(periods), max(periods), std, len(times),
                     self.samples, self.seq.missing)


class Collector:
    """Samples of a key expression, counted per key on Zenoh's thread (no decoding)."""

    def __init__(self, window: int = DEFAULT_WINDOW) -> None:
        self.window = window
        self.streams: dict[str, StreamStats] = {}
        self.lock = threading.Lock()

    def on_sample(self, sample: Any) -> None:
        """Zenoh callback: never blocks, decodes only the attachment."""
        from bus import attachment, messages

        now = time.monotonic_ns()
        key = str(sample.key_expr)
        seq = gid = None
        if sample.attachment is not None:
            try:
                att = attachment.decode(sample.attachment.to_bytes())
                seq, gid = att.seq, att.gid
            except ValueError:
                pass
        with self.lock:
            stats = self.streams.get(key)
            if stats is None:
                stats = self.streams[key] = StreamStats(key, self.window)
                stats.msgtype = messages.msgtype_of(sample.encoding, key) or str(sample.encoding)
            stats.gid = gid if gid is not None else stats.gid
            stats.add(now, seq)

    def rates(self) -> list[Rates]:
        with self.lock:
            return [self.streams[k].rates() for k in sorted(self.streams)]


def format_rates(rates: Rates) -> str:
    """One line: key, rate [Hz], period min/max/std [s], window, samples, missing."""
    if math.isnan(rates.rate_hz):
        return f"{rates.key}: {rates.samples} sample(s), no rate yet"
    return (f"{rates.key}: average rate {rates.rate_hz:.3f} Hz  min {rates.min_s:.4f} s  "
            f"max {rates.max_s:.4f} s  std dev {rates.std_s:.5f} s  window {rates.window}  "
            f"samples {rates.samples}  missing {rates.missing}")


def cmd_hz(args: argparse.Namespace, tools: SimpleNamespace) -> int:
    from bus.ros2 import input_key
    from bus.session import open_session

    config = tools.load(args.config, args.listen)
    try:
        keyexpr = input_key(args.keyexpr, config.bus.ros2.domain_id)
    except ValueError as exc:
        print(f"percept hz: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    tools.install_signals(stop)
    collector = Collector(args.window)
    printed = 0
    try:
        with open_session(config.bus, as_tool=True, wait_s=args.timeout, stop=stop) as session:
            subscriber = session.declare_subscriber(keyexpr, collector.on_sample)
            deadline = None if args.timeout is None else time.monotonic() + args.timeout
            try:
                while args.count is None or printed < args.count:
                    if stop.wait(1.0):
                        break
                    lines = [format_rates(r) for r in collector.rates()]
                    if lines:
                        print("\n".join(lines), flush=True)
                        printed += 1
                    if deadline is not None and time.monotonic() > deadline:
                        break
            finally:
                subscriber.undeclare()
    except BusError as exc:
        print(f"percept hz: {exc}", file=sys.stderr)
        return 1
    if not collector.streams:
        print(f"percept hz: no sample on {keyexpr}", file=sys.stderr)
        return 1
    return 0


def register(sub: Any, tools: SimpleNamespace) -> None:
    parser = tools.command(sub, "hz", "print the rate of the samples on a key expression", """\
Like 'ros2 topic hz': every second, per key matching KEYEXPR, the average rate over the last
--window arrivals, the min/max/std dev of the period between them [s], the samples received
and those missing (gaps in the sequence numbers of the attachments).""")
    parser.add_argument("keyexpr", help="Zenoh key expression, e.g. 'robot/**/scan', or a "
                        "ROS 2 topic as ros2:/lidar_front/scan")
    parser.add_argument("--window", type=int, default=DEFAULT_WINDOW, metavar="N",
                        help="arrivals the figures are computed over (default: %(default)s)")
    parser.add_argument("--count", type=int, metavar="N",
                        help="exit after N reports (one a second)")
    parser.add_argument("--timeout", type=float, metavar="S",
                        help="give up connecting, and stop, after S seconds (default: wait "
                             "for the daemon and report until interrupted)")
    tools.add_connect(parser)
    parser.set_defaults(func=lambda args: cmd_hz(args, tools))
