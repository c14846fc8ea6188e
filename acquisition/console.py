"""What ``percept`` writes for a person: log levels and format, and the status table.

Logging: percept's own loggers (``percept.*`` and the modules of its packages) at INFO, DEBUG
with ``--verbose``; everything else (canopen, python-can, numba, asyncio, PIL, ...) at
WARNING, INFO with ``--verbose``: a library's chatter (canopen logs every SDO transfer of the
encoder twin's server at INFO) is not the daemon's news. Under systemd (``$JOURNAL_STREAM``
set) lines carry a syslog level prefix and no timestamp, since the journal adds its own.

Zenoh's own (Rust) log is not Python logging: :func:`bus.session.open_session` sets it
to errors only unless ``RUST_LOG`` says otherwise, and it goes to stdout.
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Sequence
from typing import Any

# the top-level names of percept's loggers: ``percept.*`` and module loggers (__name__)
OWN_LOGGERS = ("percept", "bus", "acquisition", "drivers", "sims", "processing")
# third-party loggers known to talk at INFO or below; any other follows the root (WARNING)
THIRD_PARTY_LOGGERS = ("canopen", "can", "zenoh", "numba", "asyncio", "PIL", "linuxpy",
                       "urllib3", "matplotlib", "rosbags")

SYSLOG_PREFIX = {logging.DEBUG: "<7>", logging.INFO: "<6>", logging.WARNING: "<4>",
                 logging.ERROR: "<3>", logging.CRITICAL: "<2>"}


class JournalFormatter(logging.Formatter):
    """Under systemd, stderr goes to the journal: syslog level prefix, no timestamp."""

    def format(self, record: logging.LogRecord) -> str:
        text = SYSLOG_PREFIX.get(record.levelno, "<6>") + f"{record.name}: {record.getMessage()}"
        if record.exc_info:
            # one journal entry per line: the traceback's lines at the record's level too
            prefix = SYSLOG_PREFIX.get(record.levelno, "<6>")
            text += "".join(f"\n{prefix}{line}"
                            for line in self.formatException(record.exc_info).splitlines())
        return text


def setup_logging(verbose: bool, stream: Any = None) -> logging.Handler:
    """One stderr handler on the root logger; levels as the module says. Returns it."""
    handler = logging.StreamHandler(stream or sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(JournalFormatter())
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    others = logging.INFO if verbose else logging.WARNING
    root.setLevel(others)
    # named as well: a library that sets its own logger's level would not follow the root
    for name in THIRD_PARTY_LOGGERS:
        logging.getLogger(name).setLevel(others)
    for name in OWN_LOGGERS:
        logging.getLogger(name).setLevel(logging.DEBUG if verbose else logging.INFO)
    return handler


# --- percept status --------------------------------------------------------------------------
def _rate(value: Any) -> str:
    return "-" if value is None else f"{value:.1f} Hz"


def _age(value: Any) -> str:
    return "-" if value is None else f"{value:.2f} s"


# (header, cell of a device's status, right-aligned)
STATUS_COLUMNS: tuple[tuple[str, Any, bool], ...] = (
    ("device", lambda d: str(d["name"]), False),
    ("kind", lambda d: str(d["kind"]), False),
    ("state", lambda d: str(d["state"]), False),
    ("rate", lambda d: _rate(d.get("rate_hz")), True),
    ("nominal", lambda d: _rate(d.get("nominal_hz")), True),
    ("good", lambda d: str(d.get("frames_good", "-")), True),
    ("bad", lambda d: str(d.get("frames_bad", "-")), True),
    ("drops", lambda d: str(d.get("drops", "-")), True),
    ("recon", lambda d: str(d.get("reconnects", "-")), True),
    ("age", lambda d: _age(d.get("age_s")), True),
)


def format_table(headers: Sequence[str], rows: Sequence[Sequence[str]],
                 right: Sequence[bool], last: str = "", last_cells: Sequence[str] = ()
                 ) -> list[str]:
    """Columns as wide as their widest cell, two spaces apart; an optional free-width last
    column (``last`` header, ``last_cells``) left unpadded."""
    widths = [max([len(h), *(len(r[i]) for r in rows)]) for i, h in enumerate(headers)]

    def line(cells: Sequence[str], tail: str) -> str:
        text = "  ".join(c.rjust(w) if r else c.ljust(w)
                         for c, w, r in zip(cells, widths, right, strict=True))
        return (text + "  " + tail).rstrip() if tail else text.rstrip()

    out = [line(headers, last)]
    tails = list(last_cells) or [""] * len(rows)
    out.extend(line(row, tail) for row, tail in zip(rows, tails, strict=True))
    return out


def format_status(status: dict[str, Any]) -> list[str]:
    """``percept status``'s text for one daemon's reply: a heading and one row a device."""
    lines = [f"daemon {status['prefix']}: up {status['uptime_s']:.0f} s, "
             f"{'healthy' if status['healthy'] else 'UNHEALTHY'}"]
    devices = status.get("devices", [])
    rows = [[cell(d) for _, cell, _ in STATUS_COLUMNS] for d in devices]
    errors = [str(d.get("last_error") or "") for d in devices]
    lines += format_table([h for h, _, _ in STATUS_COLUMNS], rows,
                          [r for _, _, r in STATUS_COLUMNS], "last error", errors)
    ros2 = status.get("ros2")
    if ros2:
        topics = ros2.get("topics", [])
        alive = sum(1 for t in topics if t.get("alive"))
        lines.append(f"ROS 2: node {ros2['namespace']}/{ros2['node']}, domain "
                     f"{ros2['domain_id']}, {alive} of {len(topics)} topics up")
        for topic in topics:
            if topic.get("subscribers"):
                lines.append(f"  {topic['topic']} <- {', '.join(topic['subscribers'])}")
    return lines
