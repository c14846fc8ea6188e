"""Common loop of every serial twin: a device thread behind a :class:`PtyLine`.

The twin owns the timing a real device has: bytes leave at the configured baud (one byte
every ``bits_per_byte / baud`` seconds), so a driver sees the same inter-byte gaps and the
same frame wire time as on hardware. If the driver set a different speed on its end of the
line, a real UART would see framing errors: the twin then sends garbage instead.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from sims.faults import FaultPlan
from sims.pty_line import PtyLine

# Bytes reach the host in bursts, as a USB-serial adapter hands them over in packets (an FTDI
# part sends its 62 bytes, or what it has when its latency timer, 16 ms by default, runs
# out). 4 ms: a driver waiting for a 255-byte VMIN (5.1 ms at 500 kBd) wakes as often as
# with 1 ms bursts, and a SICK twin streaming 37.5 scans/s writes 150 times a second, not 550.
# A frame's final byte is still written when its wire time says.
CHUNK_S = 0.004


class SimClock:
    """World time: seconds since the simulation started, on CLOCK_MONOTONIC."""

    def __init__(self, start_mono_ns: int | None = None) -> None:
        self.start_mono_ns = time.monotonic_ns() if start_mono_ns is None else start_mono_ns

    def world_time(self, mono_ns: int | None = None) -> float:
        now = time.monotonic_ns() if mono_ns is None else mono_ns
        return (now - self.start_mono_ns) / 1e9


class SerialTwin(threading.Thread):
    """Base class: subclasses implement :meth:`serve` (one device cycle, returns when done)."""

    def __init__(self, name: str, line: PtyLine, baudrate: int, bits_per_byte: int,
                 faults: FaultPlan | None = None) -> None:
        super().__init__(name=f"twin-{name}", daemon=True)
        self.device_name = name
        self.line = line
        self.bits_per_byte = bits_per_byte
        self.set_line(baudrate)
        self.faults = faults or FaultPlan()
        self.stop_event = threading.Event()
        self.frames_sent = 0
        self.garbled_bytes = 0
        self._silent_until = 0.0
        self._replug_at: float | None = None
        self.on_frame: Callable[[bytes, int], None] | None = None  # (bytes, final-byte mono ns)

    def set_line(self, baudrate: int) -> None:
        """Change the device's line speed (a baud-change command took effect)."""
        self.baudrate = baudrate
        self.byte_time_s = self.bits_per_byte / baudrate
        # Pace writes in chunks of about CHUNK_S: 3 bytes at 9600, 200 at 500 kBd.
        self.chunk_bytes = max(1, int(CHUNK_S / self.byte_time_s))

    def client_baud_matches(self) -> bool:
        """Whether the driver's end of the line runs at our speed (else: framing errors)."""
        client = self.line.client_baud()
        return client is None or client == self.baudrate

    # --- control, from any thread -------------------------------------------------
    def silence(self, seconds: float) -> None:
        """Stop transmitting for ``seconds`` (the device hangs, the port stays)."""
        self._silent_until = time.monotonic() + seconds

    def unplug(self, replug_after_s: float | None = None) -> None:
        """Pull the cable; with ``replug_after_s`` it comes back by itself."""
        self.line.unplug()
        self._replug_at = None if replug_after_s is None else time.monotonic() + replug_after_s

    def replug(self) -> None:
        """Plug the cable back in: a new pty behind the same link, maybe with line noise."""
        self._replug_at = None
        self.line.plug()
        self.on_plugged()

    def stop(self) -> None:
        self.stop_event.set()

    def close(self) -> None:
        self.stop()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout=2.0)
        self.line.close()

    # --- for subclasses -----------------------------------------------------------
    @property
    def silenced(self) -> bool:
        return time.monotonic() < self._silent_until

    def on_plugged(self) -> None:
        """Called after a replug: a real line often shows noise as the connector mates."""
        if self.faults.garbage_on_plug:
            self.line.write(self.faults.garbage(4))

    def wait_until(self, deadline_mono: float) -> bool:
        """Sleep until ``deadline_mono`` (time.monotonic seconds); True if asked to stop."""
        remaining = deadline_mono - time.monotonic()
        if remaining > 0:
            return self.stop_event.wait(remaining)
        return self.stop_event.is_set()

    def send(self, data: bytes, whole: bool = False) -> int | None:
        """Transmit ``data`` at the line's byte rate; returns the final byte's mono ns.

        ``whole``: write it in one piece when its final byte is due (a short reply, bytes
        back to back on the wire): paced in chunks, a twin's thread preempted between two of
        them would open a silence inside the frame that no UART makes, and a driver that
        tells noise from a reply by the silence after it would be fooled by the machine's
        load. Returns None when nothing was sent (silenced, unplugged, or stopping).
        """
        if not data or self.silenced or not self.line.plugged:
            return None
        client = self.line.client_baud()
        if client is not None and client != self.baudrate:
            data = self.faults.garbage(len(data))
            self.garbled_bytes += len(data)
        start = time.monotonic()
        last_ns = None
        step = len(data) if whole else self.chunk_bytes
        for index in range(0, len(data), step):
            end = min(index + step, len(data))
            # Byte i is complete at start + (i + 1) * byte_time.
            if self.wait_until(start + end * self.byte_time_s):
                return None
            self.line.write(data[index:end])
            last_ns = time.monotonic_ns()
        self.frames_sent += 1
        if self.on_frame is not None and last_ns is not None:
            self.on_frame(data, last_ns)
        return last_ns

    def run(self) -> None:
        try:
            while not self.stop_event.is_set():
                if not self.line.plugged:
                    if self._replug_at is not None and time.monotonic() >= self._replug_at:
                        self.replug()
                    elif self.stop_event.wait(0.02):
                        break
                    continue
                self.serve()
        finally:
            self.stop_event.set()

    def serve(self) -> None:
        raise NotImplementedError
