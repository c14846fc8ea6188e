"""``percept list``: every key on the bus, with its type, rate and publisher.

Listens to ``<prefix>/**`` for ``--timeout`` seconds (default 2) and asks the queryables
under the prefix (the daemon's ``daemon/status`` and ``daemon/config``, each worker's
``status``) and the liveliness tokens. A stream's publisher is the device (or worker) its
key names, with the device's state from the daemon's status, and the attachment's source id
(GID, first 8 hex digits). Rates [Hz] are over the window: a stream slower than one sample
in it shows its count only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from bus.errors import BusError
from percept.bag.topics import key_chunks
from percept.commands.hz import Collector

DEFAULT_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class Row:
    """One line of the listing."""

    key: str
    type: str
    rate_hz: float | None
    samples: int
    missing: int
    publisher: str
    source: str


def publisher_of(key: str, prefix: str) -> str:
    """The device or worker a key names: ``<prefix>/<kind>/<device>/...`` -> ``device``,
    ``<prefix>/processing/<worker>/...`` -> ``worker <worker>``; else ``""``."""
    chunks = key_chunks(key, prefix)
    if chunks is None or len(chunks) < 2:
        return ""
    if chunks[0] == "processing":
        return f"worker {chunks[1]}"
    if chunks[0] == "daemon":
        return "daemon"
    if chunks[0] == "sim":
        return "simulation"
    return chunks[1]


def rows(collector: Collector, prefix: str, devices: dict[str, dict[str, Any]],
         window_s: float) -> list[Row]:
    """The listing's streams, sorted by key; ``devices``: the daemon's status by name."""
    out = []
    for rates in collector.rates():
        stats = collector.streams[rates.key]
        name = publisher_of(rates.key, prefix)
        device = devices.get(name)
        publisher = f"{name} ({device['state']})" if device else name
        rate = rates.rate_hz if rates.samples >= 2 else None
        out.append(Row(rates.key, stats.msgtype, rate, rates.samples, rates.missing, publisher,
                       stats.gid.hex()[:8] if stats.gid else "-"))
    return out


def format_rows(table: list[Row]) -> list[str]:
    """Columns as wide as their contents."""
    head = ("KEY", "TYPE", "RATE", "SAMPLES", "MISSING", "PUBLISHER", "GID")
    body = [(r.key, r.type, "-" if r.rate_hz is None else f"{r.rate_hz:.2f} Hz",
             str(r.samples), str(r.missing), r.publisher or "-", r.source) for r in table]
    widths = [max(len(str(c)) for c in column) for column in zip(head, *body, strict=True)]
    return ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
            for line in (head, *body)]


def cmd_list(args: argparse.Namespace, tools: SimpleNamespace) -> int:
    from bus.session import open_session

    config = tools.load(args.config, args.listen)
    prefix = config.bus.prefix
    stop = threading.Event()
    tools.install_signals(stop)
    collector = Collector()
    queryables: dict[str, str] = {}
    tokens: list[str] = []
    status: dict[str, Any] = {}
    try:
        with open_session(config.bus, as_tool=True, wait_s=args.timeout, stop=stop) as session:
            subscriber = session.declare_subscriber(f"{prefix}/**", collector.on_sample)
            started = time.monotonic()
            try:
                for reply in session.get(f"{prefix}/**", timeout=args.timeout):
                    if reply.ok is None:
                        continue
                    key = str(reply.ok.key_expr)
                    queryables[key] = str(reply.ok.encoding)
                    if key == f"{prefix}/daemon/status":
                        with contextlib.suppress(ValueError):
                            status = json.loads(reply.ok.payload.to_bytes())
                for reply in session.liveliness().get(f"{prefix}/**", timeout=args.timeout):
                    if reply.ok is not None:
                        tokens.append(str(reply.ok.key_expr))
                stop.wait(max(0.0, args.timeout - (time.monotonic() - started)))
            finally:
                subscriber.undeclare()
    except BusError as exc:
        print(f"percept list: {exc}", file=sys.stderr)
        return 1
    devices = {d["name"]: d for d in status.get("devices", []) if "name" in d}
    table = rows(collector, prefix, devices, args.timeout)
    if not table and not queryables and not tokens:
        print(f"percept list: nothing on {prefix}/** within {args.timeout:g} s "
              f"(connect {', '.join(config.bus.listen)})", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"streams": [r.__dict__ for r in table],
                          "queryables": [{"key": k, "encoding": e}
                                         for k, e in sorted(queryables.items())],
                          "liveliness": sorted(tokens)}))
        return 0
    print("\n".join(format_rows(table)))
    if queryables:
        print("\nqueryables:")
        for key, encoding in sorted(queryables.items()):
            print(f"  {key}  {encoding}")
    if tokens:
        print("\nliveliness tokens (devices streaming):")
        for key in sorted(tokens):
            print(f"  {key}")
    return 0


def register(sub: Any, tools: SimpleNamespace) -> None:
    parser = tools.command(sub, "list", "list every key on the bus: type, rate, publisher", """\
Listen to every key under the prefix for --timeout seconds, then list each stream's key,
type (from its encoding), rate, samples, samples missing (sequence gaps), publisher (the
device or worker of the key, with the device's state from the daemon's status) and source
id (the attachment's GID); then the queryables and liveliness tokens that answered.""")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help="seconds to sample the bus (and to wait for the daemon) "
                             "(default: %(default)s)")
    parser.add_argument("--json", action="store_true",
                        help="one JSON object: streams, queryables, liveliness")
    tools.add_connect(parser)
    parser.set_defaults(func=lambda args: cmd_list(args, tools))
