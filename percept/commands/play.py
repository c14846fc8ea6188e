"""``percept play BAG [KEYEXPR ...]``: a recorded bag back on the bus (:mod:`percept.bag.player`).

By default play stands in for the daemon: it opens its own session the way the daemon does
([bus] mode, listen and connect of the config, or --listen), so workers and tools connect to
it as to the daemon. With ``--client`` it joins a running daemon's bus as a client instead.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

__all__ = ["register"]

DESCRIPTION = """\
Play a bag recorded by 'percept record' (or a directory of its split bags, in order) on the
bus: every message on its original percept key, with its original CDR bytes, encoding and
attachment (sequence numbers as recorded, or 1, 2, ... per key with --renumber), at the
times it was received scaled by 1/--rate, in the order it was received; with [ros2] enabled
also on the ROS 2 (rmw_zenoh) topics. Play stands in for the daemon: it listens on the
config's endpoints (or --listen) so workers and 'percept echo' connect to it; --client joins
a running daemon's bus instead. The daemon's status and config queries are not answered."""


def register(sub: Any, tools: Any) -> None:
    parser = tools.command(sub, "play", "play a recorded bag on the bus", DESCRIPTION)
    parser.add_argument("bag", metavar="BAG", help="a bag directory, a directory of split "
                        "bags, or an .mcap file")
    parser.add_argument("keyexprs", metavar="KEYEXPR", nargs="*",
                        help="play only keys these Zenoh key expressions match (default: all)")
    parser.add_argument("--rate", type=float, default=1.0, metavar="R",
                        help="speed factor of the recorded timing (default %(default)s)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--renumber", action="store_true",
                        help="sequence numbers 1, 2, ... per key, rising across --loop "
                             "passes (default: as recorded, so a gap counter sees the "
                             "recording's gaps)")
    parser.add_argument("--wait-for-subscriber", type=float, metavar="S", default=0.0,
                        help="wait up to S seconds for a subscriber of a played key before "
                             "the first message (default: start at once)")
    parser.add_argument("--client", action="store_true",
                        help="connect as a client to the running daemon's bus instead of "
                             "listening in its place")
    parser.add_argument("--config", metavar="FILE",
                        help="config whose [bus] and [ros2] to use (default: the built-in "
                             "robot's)")
    tools.add_listen(parser, tool=False)
    parser.set_defaults(func=lambda args: cmd_play(args, tools))


def cmd_play(args: argparse.Namespace, tools: Any) -> int:
    from bus.errors import BusError
    from bus.session import open_session
    from percept.bag.player import Player
    from percept.bag.writer import BagError

    config = tools.load(args.config, args.listen)
    if not args.rate > 0:
        print("percept play: --rate must be > 0", file=sys.stderr)
        return 2
    stop = threading.Event()
    tools.install_signals(stop)
    try:
        session = open_session(config.bus, as_tool=args.client, wait_s=None, stop=stop)
    except BusError as exc:
        if stop.is_set():
            return 0
        hint = "" if args.client else " (a daemon listening there? then use --client)"
        print(f"percept play: {exc}{hint}", file=sys.stderr)
        return 1
    with session:
        try:
            player = Player(session, args.bag, rate=args.rate, loop=args.loop,
                            renumber=args.renumber, keyexprs=args.keyexprs,
                            prefix=config.bus.prefix, ros2=config.bus.ros2)
        except BagError as exc:
            print(f"percept play: {exc}", file=sys.stderr)
            return 1
        try:
            deadline = time.monotonic() + args.wait_for_subscriber
            while (args.wait_for_subscriber > 0 and not player.matched()
                   and time.monotonic() < deadline and not stop.wait(0.05)):
                pass
            start = time.monotonic()
            stats = player.run(stop)
            elapsed = time.monotonic() - start
        finally:
            player.close()
    print(f"played {stats.messages} messages, {stats.bytes / 1e6:.1f} MB in {elapsed:.1f} s "
          f"({stats.passes} passes) on {len(player.keys)} keys; at most "
          f"{stats.max_late_s * 1e3:.1f} ms behind the recorded timing", file=sys.stderr)
    return 0
