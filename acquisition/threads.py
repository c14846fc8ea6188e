"""How promptly the daemon's threads take turns at the interpreter.

Python hands the GIL to a thread that waits for it only after the running thread has held it
for the switch interval, 5 ms by default. The daemon is many threads with deadlines finer
than that: a PSD session switches its emitters at slot boundaries a few milliseconds apart
and must wake on time, serial sessions stamp bytes as they arrive, and in-process twins
stand in for hardware and kernel timers that never wait for the daemon's Python. With one
busy thread beside them (a frame being converted, a CPU-bound twin), a 5 ms hand-off made a
buffered PSD session at 50 Hz late at every slot boundary and measure nothing at all
(``python -m bench.timing_figures``); at 0.25 ms it measures as with nothing beside it, and
the extra hand-offs cost no throughput that could be told from the noise (two CPU-bound
threads: the same iterations a second within +-20 % run to run at 5 ms and at 0.25 ms).
"""

from __future__ import annotations

import contextlib
import sys
import threading

__all__ = ["SWITCH_INTERVAL_S", "name_native_thread", "opencv_in_the_calling_thread",
           "prompt_thread_handoff"]

SWITCH_INTERVAL_S = 0.00025


def prompt_thread_handoff() -> None:
    """Make a waiting thread get the interpreter within :data:`SWITCH_INTERVAL_S` [s]
    (``sys.setswitchinterval``; process-wide). Called by the daemon and ``percept sim``
    before they start threads."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)


def opencv_in_the_calling_thread() -> None:
    """OpenCV without its worker pool (``cv2.setNumThreads(1)``): a frame's colour conversion
    and resampling run in the device's own thread. Each is about a millisecond; split over
    both cores of a machine the daemon, the twins and the workers already keep busy, a call
    waits for the second core and took about a fifth more CPU (warpAffine of a PAL frame,
    0.86 against 1.07 ms on an idle machine). A no-op until ``cv2`` is imported elsewhere."""
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(1)


def name_native_thread(name: str) -> None:
    """Give the calling thread ``name`` (its first 15 bytes) where the kernel keeps it, so
    ``top -H``, ``ps -L`` and ``perf`` show which device a thread serves. Linux only
    (``/proc/self/task/<tid>/comm``); elsewhere, or when refused, nothing happens."""
    path = f"/proc/self/task/{threading.get_native_id()}/comm"
    with contextlib.suppress(OSError), open(path, "wb") as comm:
        comm.write(name.encode("utf-8", "replace")[:15])
