"""``percept view``: the daemon's bus as a Foxglove WebSocket server (see
:mod:`percept.foxglove_bridge`)."""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from types import SimpleNamespace
from typing import Any

log = logging.getLogger("percept.view")

DESCRIPTION = """\
Serve the daemon's bus to Foxglove (the Foxglove WebSocket protocol, foxglove-sdk): every
stream a channel on its ROS 2 topic (/sonar_front/range, /lidar_front/scan, /diagnostics, ...)
with its ros2msg schema, the CDR bytes unchanged; /tf_static from the devices' mounts and, on
the simulated robot, /tf from its ground truth. Only what a viewer subscribes to is fetched
from the bus; images go to each viewer at most --image-hz a camera, so a slow viewer never
slows acquisition. In Foxglove: Open connection, Foxglove WebSocket, ws://HOST:PORT; then
import the layout foxglove/percept_layout.json. Binds to 127.0.0.1 unless --host says
otherwise."""


def register(sub: Any, tools: SimpleNamespace) -> None:
    parser = tools.command(sub, "view", "serve the bus to Foxglove (WebSocket)", DESCRIPTION)
    parser.add_argument("--port", type=int, default=8765,
                        help="WebSocket port (default: %(default)s; 0: any free port)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default: %(default)s, this machine only; "
                             "0.0.0.0 opens it to the network)")
    parser.add_argument("--image-hz", type=float, default=10.0, metavar="HZ",
                        help="most images a viewer gets per camera a second "
                             "(default: %(default)s; 0: every image)")
    parser.add_argument("--timeout", type=float, default=None, metavar="S",
                        help="give up after S seconds if the daemon cannot be reached "
                             "(default: wait for it)")
    tools.add_connect(parser)
    parser.set_defaults(func=lambda args: cmd_view(args, tools))


def cmd_view(args: argparse.Namespace, tools: SimpleNamespace) -> int:
    from bus.session import open_session
    from percept.foxglove_bridge import FoxgloveBridge, ViewError

    if not 0 <= args.port <= 65535:
        print(f"percept view: --port {args.port} is not a TCP port", file=sys.stderr)
        return 2
    config = tools.load(args.config, args.listen)
    stop = threading.Event()
    tools.install_signals(stop)
    with open_session(config.bus, as_tool=True, wait_s=args.timeout, stop=stop) as session:
        bridge = FoxgloveBridge(config, session, host=args.host, port=args.port,
                                image_hz=args.image_hz)
        try:
            bridge.start()
        except ViewError as exc:
            print(f"percept view: {exc}", file=sys.stderr)
            return 1
        try:
            print(f"percept view: ws://{args.host}:{bridge.port} ({len(bridge.channels)} "
                  f"channels; bus {', '.join(config.bus.listen)})", flush=True)
            last_dropped = 0
            while not stop.wait(30.0):
                stats = bridge.stats()
                if stats["dropped"] > last_dropped:
                    log.warning("%d samples dropped on the way to the viewers (%d clients)",
                                stats["dropped"] - last_dropped, len(stats["clients"]))
                    last_dropped = stats["dropped"]
        finally:
            bridge.close()
    return 0
