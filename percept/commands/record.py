"""``percept record OUTDIR [KEYEXPR ...]``: the bus into a rosbag2 bag (MCAP storage).

A Zenoh client of the running daemon (like ``percept echo``). Progress on stderr every
``--progress`` seconds, a summary at the end (:func:`percept.bag.recorder.format_summary`).
Layout and timestamps: :mod:`percept.bag`; splitting and gaps: :mod:`percept.bag.recorder`.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

__all__ = ["register"]

DESCRIPTION = """\
Record key expressions of the daemon's bus (default '<prefix>/**': every percept stream, not
the ROS 2 mirror keys) into a rosbag2 bag in MCAP storage at OUTDIR (metadata.yaml,
OUTDIR.mcap, gaps.json), one topic per stream named as under [ros2], with every message
definition embedded. Log time = acquisition time (the attachment's), publish time = receive
time, sequence = the sample's sequence number. With --max-bytes or --max-duration, OUTDIR
is a directory of bags OUTDIR/<name>_0, <name>_1, ... Ctrl-C stops and closes the bag; a
full disk closes it too. Prints progress on stderr and, at the end, the messages each
topic is missing (sequence gaps) and the recorder's own drops."""


def register(sub: Any, tools: Any) -> None:
    parser = tools.command(sub, "record", "record the bus into a rosbag2 (MCAP) bag",
                           DESCRIPTION)
    parser.add_argument("outdir", metavar="OUTDIR", help="the bag to create (must not exist)")
    parser.add_argument("keyexprs", metavar="KEYEXPR", nargs="*",
                        help="Zenoh key expressions to record (default '<prefix>/**'); "
                             "ros2:/topic records a ROS 2 topic's rmw_zenoh key")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds (default: until interrupted)")
    parser.add_argument("--max-bytes", type=int, metavar="N",
                        help="start a new bag before one's file would pass N bytes")
    parser.add_argument("--max-duration", type=float, metavar="S",
                        help="start a new bag once one spans S seconds")
    parser.add_argument("--topics", action="store_true",
                        help="progress and summary per topic")
    parser.add_argument("--progress", type=float, default=5.0, metavar="S",
                        help="seconds between progress lines (default %(default)s; 0: none)")
    parser.add_argument("--min-free", type=float, default=64.0, metavar="MB",
                        help="stop (closing the bag) when the disk has less than MB "
                             "megabytes free (default %(default)s)")
    parser.add_argument("--timeout", type=float, metavar="S",
                        help="give up after S seconds without reaching the daemon "
                             "(default: wait)")
    tools.add_connect(parser)
    parser.set_defaults(func=lambda args: cmd_record(args, tools))


def _progress(recorder: Any, last: dict[str, Any], elapsed: float, per_topic: bool) -> str:
    now = time.monotonic()
    dt = max(1e-9, now - last["t"])
    rate = (recorder.messages - last["messages"]) / dt
    mbps = (recorder.bytes - last["bytes"]) / dt / 1e6
    lines = [f"record {elapsed:6.1f} s: {rate:7.1f} msg/s {mbps:7.2f} MB/s, "
             f"{recorder.bytes / 1e6:.1f} MB in {max(1, len(recorder.bags))} bag(s), "
             f"queue {recorder.queued()}, recorder drops {recorder.dropped}"]
    if per_topic:
        for key, s in sorted(recorder.streams.items(), key=lambda kv: kv[1].topic):
            m0, b0 = last["streams"].get(key, (0, 0))
            lines.append(f"  {s.topic:40s} {(s.messages - m0) / dt:7.1f} msg/s "
                         f"{(s.bytes - b0) / dt / 1e6:7.2f} MB/s  missing {s.missing}")
    last.update(t=now, messages=recorder.messages, bytes=recorder.bytes,
                streams={k: (s.messages, s.bytes) for k, s in recorder.streams.items()})
    return "\n".join(lines)


def cmd_record(args: argparse.Namespace, tools: Any) -> int:
    from bus.errors import BusError
    from bus.ros2 import input_key
    from bus.session import open_session
    from percept.bag.recorder import Recorder, format_summary
    from percept.bag.writer import BagError

    config = tools.load(args.config, args.listen)
    for name, value in (("--max-bytes", args.max_bytes), ("--max-duration", args.max_duration),
                        ("--duration", args.duration)):
        if value is not None and value <= 0:
            print(f"percept record: {name} must be > 0", file=sys.stderr)
            return 2
    try:
        keys = [input_key(k, config.bus.ros2.domain_id) for k in args.keyexprs] or [
            f"{config.bus.prefix}/**"]
    except ValueError as exc:
        print(f"percept record: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    tools.install_signals(stop)
    try:
        session = open_session(config.bus, as_tool=True, wait_s=args.timeout, stop=stop)
    except BusError:
        if stop.is_set():
            return 0
        raise
    with session:
        try:
            recorder = Recorder(session, args.outdir, keys, config.bus.prefix,
                                config.bus.ros2, max_bytes=args.max_bytes,
                                max_duration_s=args.max_duration,
                                min_free_bytes=int(args.min_free * 1e6))
        except BagError as exc:
            print(f"percept record: {exc}", file=sys.stderr)
            return 2
        start = time.monotonic()
        recorder.start()
        print(f"recording {', '.join(keys)} to {args.outdir}", file=sys.stderr, flush=True)
        last: dict[str, Any] = {"t": start, "messages": 0, "bytes": 0, "streams": {}}
        next_progress = start + args.progress if args.progress > 0 else float("inf")
        deadline = float("inf") if args.duration is None else start + args.duration
        try:
            while not stop.is_set() and not recorder.finished.is_set():
                now = time.monotonic()
                if now >= deadline:
                    break
                if now >= next_progress:
                    print(_progress(recorder, last, now - start, args.topics),
                          file=sys.stderr, flush=True)
                    next_progress += args.progress
                stop.wait(min(0.2, max(0.0, min(deadline, next_progress) - now)))
        finally:
            recorder.stop()
        elapsed = time.monotonic() - start
    print("\n".join(format_summary(recorder, elapsed, args.topics)), file=sys.stderr,
          flush=True)
    return 1 if recorder.error else 0
