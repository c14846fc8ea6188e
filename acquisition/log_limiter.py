"""Rate-limited log lines: the same warning for the same cause once, then a count.

A device that keeps failing the same way (a camera that is not there, a port that stays
absent) would otherwise write one line per back-off, for hours. :class:`RepeatLimiter` lets
the first occurrence of a key through, counts the ones that follow, and lets the next one
through once ``period_s`` has passed since the last line, with the count::

    framegrabber:camera_left: no frame for 0.57 s; retrying in 0.1 s
    framegrabber:camera_left: no frame for 0.61 s; retrying in 0.1 s (repeated 12 times in
    the last 30 s)

:meth:`RepeatLimiter.flush` (the daemon's main loop calls it) reports counts whose period has
passed with no new occurrence to carry them, so a burst that stopped is still counted.

The key is the caller's: the daemon uses (link, cause) with :func:`cause_of` as the cause,
the message with its numbers masked, so "no frame for 0.57 s" and "no frame for 0.61 s" are
the same cause. The clock is injectable (tests use a fake one).
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

REPEAT_PERIOD_S = 30.0

_NUMBER = re.compile(r"\d+(?:\.\d+)?")


def cause_of(message: str) -> str:
    """``message`` with every number masked: what stays the same when a failure repeats."""
    return _NUMBER.sub("#", message)


@dataclass
class _Entry:
    emitted: float                     # when the last line for the key was written
    suppressed: int = 0                # occurrences since then, not written
    last: tuple[logging.Logger, int, str, tuple[Any, ...]] | None = None


class RepeatLimiter:
    """Writes a key's first line, then at most one line every ``period_s`` with a count."""

    def __init__(self, period_s: float = REPEAT_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self.clock = clock
        self._entries: dict[Hashable, _Entry] = {}
        self._lock = threading.Lock()   # supervisors log from their own threads

    def log(self, logger: logging.Logger, level: int, key: Hashable, msg: str, *args: Any,
            exc_info: Any = None) -> bool:
        """Log ``msg % args`` unless ``key`` was logged less than ``period_s`` ago (then
        count it). Returns whether a line was written."""
        now = self.clock()
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and now - entry.emitted < self.period_s:
                entry.suppressed += 1
                entry.last = (logger, level, msg, args)
                return False
            repeated = 0 if entry is None else entry.suppressed + 1
            since = 0.0 if entry is None else now - entry.emitted
            self._entries[key] = _Entry(now)
        self._write(logger, level, msg, args, repeated, since, exc_info)
        return True

    def warning(self, logger: logging.Logger, key: Hashable, msg: str, *args: Any,
                exc_info: Any = None) -> bool:
        return self.log(logger, logging.WARNING, key, msg, *args, exc_info=exc_info)

    def flush(self) -> int:
        """Write the counts of keys whose period has passed since their last line (the last
        suppressed message, with the count; the next period starts then); forget keys quiet
        for a period. Returns the number of lines written."""
        now = self.clock()
        pending = []
        with self._lock:
            for key, entry in list(self._entries.items()):
                if now - entry.emitted < self.period_s:
                    continue
                if entry.suppressed and entry.last is not None:
                    pending.append((entry.last, entry.suppressed, now - entry.emitted))
                    self._entries[key] = _Entry(now)   # a line now: the next period starts
                else:
                    del self._entries[key]   # quiet for a period: its next line is a first
        for (logger, level, msg, args), count, since in pending:
            self._write(logger, level, msg, args, count, since, None)
        return len(pending)

    @staticmethod
    def _write(logger: logging.Logger, level: int, msg: str, args: tuple[Any, ...],
               repeated: int, since: float, exc_info: Any) -> None:
        if repeated:
            times = "1 time" if repeated == 1 else f"{repeated} times"
            msg = f"{msg} (repeated {times} in the last {since:.0f} s)"
        logger.log(level, msg, *args, exc_info=exc_info)
