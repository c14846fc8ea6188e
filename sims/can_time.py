"""When a node twin's frame is on the bus: its ``Message.timestamp``.

python-can's ``virtual`` channel stamps a message with ``time.time()`` as it is sent, a moment
after the node twin measured what the frame carries, and longer whenever the twin's thread is
preempted between the two. A real node transmits what it measured within microseconds, and the
adapter stamps the frame's reception from that: the node twins send on a channel opened with
``preserve_timestamps`` and stamp each frame with the instant they measured what it carries,
and the adapter twin reads a frame's instant back with the same map, so a frame's adapter stamp
follows its measurement by its wire time, however the threads were scheduled.
"""

from __future__ import annotations

import time

# epoch minus CLOCK_MONOTONIC, once per process: the nodes' stamps and the adapter's reading
# of them (and of stamps python-can made with time.time()) agree to the nanosecond
WALL_MINUS_MONO_NS = time.time_ns() - time.monotonic_ns()


def bus_timestamp(mono_ns: int) -> float:
    """``Message.timestamp`` (epoch s) of a frame sent at CLOCK_MONOTONIC ``mono_ns``."""
    return (mono_ns + WALL_MINUS_MONO_NS) / 1e9


def bus_mono_s(timestamp: float) -> float:
    """CLOCK_MONOTONIC [s] of a ``Message.timestamp`` from the virtual channel."""
    return timestamp - WALL_MINUS_MONO_NS / 1e9
