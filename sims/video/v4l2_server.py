"""The frame-grabber twin's capture device: V4L2 semantics served on a Unix socket.

The device side of :mod:`drivers.video.simv4l2` (the wire format is documented there). It
behaves as a vb2 video decoder driver does:

- **Format negotiation adjusts, never fails** (as S_FMT must): the width becomes the
  decoder's native line (720 at 13.5 MHz, 768 at 14.75 MHz; this decoder does not scale),
  a height above one field's 288 lines becomes 576 in an interlaced layout, otherwise one
  field; ``ANY`` becomes ``INTERLACED`` (576) or ``BOTTOM`` (288) as bttv does; ``NONE``
  (progressive) becomes ``INTERLACED``; the bottom-first layouts (``SEQ_BT``,
  ``INTERLACED_BT``: the older field is the bottom one) become their top-first twins on a
  top-first (PAL) signal, as bttv maps SEQ_BT to SEQ_TB; GREY, YUYV and UYVY only (else YUYV).
- **Buffers** are taken at the start of a frame: a frame that starts with no queued buffer
  is dropped, and ``sequence`` (frames since STREAMON, both fields of an ALTERNATE frame
  share it) counts it all the same, so the consumer sees the gap.
- **Stamps**: CLOCK_MONOTONIC at the end of the frame (the buffer's last field), flags
  ``TIMESTAMP_MONOTONIC | TSTAMP_SRC_EOF``; ``field`` per buffer (TOP/BOTTOM in ALTERNATE).
- **No signal** (sync lost, the wrong input or standard): no frames arrive and ``sequence``
  stands still (nothing was received); QUERYSTD answers 0. The first frame after the decoder
  locks again carries ``V4L2_BUF_FLAG_ERROR``.

Timing of frame ``n`` (PAL, older field first): its first field is transmitted during
``[t0 + n F, t0 + n F + F/2)`` (``t0`` on a grid shared by all cameras of one simulation when
genlocked, so a stereo pair exposes together) and its second during the next half frame,
``F`` = 40 ms.
The producer renders field ``k`` at the middle of its exposure, ``T_k - exposure_s / 2``
where ``T_k`` is the start of the field's transmission (a frame-transfer CCD moves the
charge at the vertical retrace; the exposure ends there).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import logging
import mmap
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from drivers.video import source as v
from drivers.video.simv4l2 import MAX_PACKET, pack, unpack
from drivers.video.standards import PAL, SamplingScheme, VideoStandard, pixel_aspect

log = logging.getLogger(__name__)

FIELD_LINES = 288
FOURCCS = ("GREY", "YUYV", "UYVY")
INTERLACED_LAYOUTS = (v.FIELD_INTERLACED, v.FIELD_INTERLACED_TB, v.FIELD_INTERLACED_BT,
                      v.FIELD_SEQ_TB, v.FIELD_SEQ_BT, v.FIELD_ALTERNATE)
MAX_BUFFERS = 32
QUEUE_OPS = ("reqbufs", "qbuf", "streamon", "streamoff")


class FrameProducer(Protocol):
    """Makes the pixels of one frame for the device.

    ``fields(frame, t_first, t_second, fmt)`` returns the two fields in transmission order
    (older first), each uint8 (288, bytesperline) in ``fmt``'s pixel format, or None when
    the decoder has no lock on a signal for this frame. ``t_*`` are world times [s] at the
    middle of each field's exposure. ``locked_again`` tells the device the decoder has just
    re-acquired lock (the frame gets the ERROR flag).
    """

    def fields(self, frame: int, t_first: float, t_second: float,
               fmt: v.CaptureFormat) -> tuple[np.ndarray, np.ndarray] | None: ...


@dataclass
class DeviceCounters:
    frames: int = 0       # frames the signal carried while streaming (sequence advances)
    delivered: int = 0    # buffers handed to the consumer
    dropped: int = 0      # frames with no queued buffer at their start
    no_signal: int = 0    # frames without lock
    overrun: int = 0      # frames lost because the twin's rendering ran late


class GrabberDevice:
    """The decoder's state: input, standard, format, buffers, and the frame clock."""

    def __init__(self, producer: FrameProducer, scheme: SamplingScheme,
                 standard: VideoStandard = PAL, exposure_s: float | None = None,
                 inputs: tuple[str, ...] = ("Composite0", "S-Video0"),
                 world_time: Callable[[int], float] | None = None,
                 epoch_ns: int | None = None) -> None:
        self.producer = producer
        self.epoch_ns = epoch_ns    # genlock: frames start on this grid (None: at STREAMON)
        self.scheme = scheme
        self.signal_standard = standard
        self.exposure_s = standard.field_s if exposure_s is None else exposure_s
        self.inputs = inputs
        self.world_time = world_time or (lambda mono_ns: mono_ns / 1e9)
        self.input = 0
        self.std = v.STD_PAL if standard is PAL else v.STD_NTSC_M
        self.fmt = self._adjust(scheme.active_samples, 2 * FIELD_LINES, "GREY",
                                v.FIELD_INTERLACED)
        self.counters = DeviceCounters()
        self.no_signal_until_ns = 0  # fault: the camera's signal is gone until then
        self._was_unlocked = False
        self._reset_streaming()

    def _reset_streaming(self) -> None:
        self.generation = getattr(self, "generation", 0) + 1   # buffers and stream identity
        self.streaming = False
        self.count = 0
        self.length = 0
        self.memory: mmap.mmap | None = None
        self.memfd = -1
        self.queued: list[int] = []
        self.sequence = 0
        self.t0_ns = 0
        self.next_frame = 0

    # --- negotiation ---------------------------------------------------------------------
    def _adjust(self, width: int, height: int, fourcc: str, field: int) -> v.CaptureFormat:
        fourcc = fourcc if fourcc in FOURCCS else "YUYV"
        width = self.scheme.active_samples
        if field == v.FIELD_ANY:
            field = v.FIELD_INTERLACED if height > FIELD_LINES else v.FIELD_BOTTOM
        elif field == v.FIELD_NONE:
            field = v.FIELD_INTERLACED
        if self.signal_standard.top_field_first:    # bottom-first layouts: as bttv, top-first
            field = {v.FIELD_SEQ_BT: v.FIELD_SEQ_TB,
                     v.FIELD_INTERLACED_BT: v.FIELD_INTERLACED_TB}.get(field, field)
        if field in (v.FIELD_TOP, v.FIELD_BOTTOM, v.FIELD_ALTERNATE):
            height = FIELD_LINES
        else:
            height = 2 * FIELD_LINES
        bytesperline = width * (1 if fourcc == "GREY" else 2)
        return v.CaptureFormat(width, height, fourcc, field, bytesperline,
                               bytesperline * height)

    def lose_signal(self, seconds: float) -> None:
        """No video for ``seconds`` from now (the camera's cable, a dead camera)."""
        self.no_signal_until_ns = time.monotonic_ns() + round(seconds * 1e9)

    def signal_present(self) -> bool:
        return self.input == 0 and time.monotonic_ns() >= self.no_signal_until_ns

    def locked(self) -> bool:
        standard_ok = bool(self.std & (v.STD_PAL if self.signal_standard is PAL
                                       else v.STD_NTSC_M))
        return self.signal_present() and standard_ok

    # --- ioctls ------------------------------------------------------------------------------
    def ioctl(self, op: str, args: dict[str, Any]) -> tuple[dict[str, Any], int | None]:
        """One request; returns (reply, fd to pass or None). Raises OSError-like ValueError."""
        if op == "querycap":
            return {"driver": "percept-grabber", "card": "percept analog camera twin",
                    "bus_info": "platform:percept-sim", "inputs": list(self.inputs),
                    "streaming": True}, None
        if op == "s_input":
            index = int(args["index"])
            if not 0 <= index < len(self.inputs):
                raise _Errno("EINVAL", f"no input {index}")
            if self.streaming:
                raise _Errno("EBUSY", "streaming")
            self.input = index
            return {}, None
        if op == "s_std":
            std = int(args["std"])
            if not std & (v.STD_PAL | v.STD_NTSC_M):
                raise _Errno("EINVAL", f"standard {std:#x} not supported")
            if self.streaming:
                raise _Errno("EBUSY", "streaming")
            self.std = std
            return {}, None
        if op == "querystd":
            present = self.signal_present()
            return {"std": (v.STD_PAL if self.signal_standard is PAL else v.STD_NTSC_M)
                    if present else 0}, None
        if op in ("s_fmt", "g_fmt"):
            if op == "s_fmt":
                if self.count:
                    raise _Errno("EBUSY", "buffers allocated")
                self.fmt = self._adjust(int(args["width"]), int(args["height"]),
                                        str(args["fourcc"]), int(args["field"]))
            f = self.fmt
            return {"width": f.width, "height": f.height, "fourcc": f.fourcc,
                    "field": f.field, "bytesperline": f.bytesperline,
                    "sizeimage": f.sizeimage}, None
        if op == "cropcap":
            w, h = self.scheme.active_samples, 2 * FIELD_LINES
            aspect = pixel_aspect(self.signal_standard, self.scheme)
            return {"bounds": [0, 0, w, h], "defrect": [0, 0, w, h],
                    "pixelaspect": [aspect.numerator, aspect.denominator]}, None
        if op == "reqbufs":
            return self._reqbufs(int(args["count"]))
        if op == "qbuf":
            index = int(args["index"])
            if not 0 <= index < self.count or index in self.queued:
                raise _Errno("EINVAL", f"buffer {index} cannot be queued")
            self.queued.append(index)
            return {}, None
        if op == "streamon":
            if not self.count:
                raise _Errno("EINVAL", "no buffers")
            if not self.streaming:
                self.streaming = True
                self.generation += 1
                self.t0_ns = self._frame_grid(time.monotonic_ns())
                self.next_frame = 0
                self.sequence = 0
            return {}, None
        if op == "streamoff":
            self.streaming = False
            self.generation += 1
            self.queued.clear()
            return {}, None
        raise _Errno("ENOTTY", f"unknown request {op!r}")

    def _reqbufs(self, count: int) -> tuple[dict[str, Any], int | None]:
        if self.streaming:
            raise _Errno("EBUSY", "streaming")
        self.free()
        count = max(0, min(count, MAX_BUFFERS))
        if count == 0:
            return {"count": 0, "length": 0}, None
        self.length = self.fmt.sizeimage
        self.memfd = os.memfd_create("percept-grabber-buffers")
        os.ftruncate(self.memfd, count * self.length)
        self.memory = mmap.mmap(self.memfd, count * self.length)
        self.count = count
        return {"count": count, "length": self.length}, self.memfd

    def free(self) -> None:
        if self.memory is not None:
            self.memory.close()
        if self.memfd >= 0:
            os.close(self.memfd)
        self._reset_streaming()

    # --- the frame clock -------------------------------------------------------------------
    def _frame_grid(self, now_ns: int) -> int:
        """The first frame start at or after ``now_ns``: on the shared grid when genlocked
        (cameras of one robot, a stereo pair, share the sync generator), else now."""
        if self.epoch_ns is None:
            return now_ns
        frame_ns = round(self.frame_s() * 1e9)
        return self.epoch_ns + -(-(now_ns - self.epoch_ns) // frame_ns) * frame_ns

    def frame_s(self) -> float:
        return self.signal_standard.frame_s

    def next_event_ns(self) -> int | None:
        """When the next frame starts (None when not streaming)."""
        if not self.streaming:
            return None
        return self.t0_ns + round(self.next_frame * self.frame_s() * 1e9)

    def run_frame(self, send: Callable[[dict[str, Any]], None],
                  wait_until: Callable[[int], bool],
                  compute: Callable[[Callable[[], Any]], Any] = lambda fn: fn()) -> None:
        """Capture the frame that starts now: claim a buffer, produce, deliver at EOF.

        The signal does not wait for the twin: if rendering the last frame ran past this
        one's start, the frames whose start has passed are lost (``overrun``; the sequence
        counts them, as a decoder counts frames it had no buffer for)."""
        frame_ns = round(self.frame_s() * 1e9)
        late = (time.monotonic_ns() - (self.t0_ns + self.next_frame * frame_ns)) // frame_ns
        if late > 0:
            self.next_frame += late
            self.counters.overrun += late
            if self.locked():
                self.sequence += late
        n = self.next_frame
        self.next_frame += 1
        start_ns = self.t0_ns + n * frame_ns
        field_ns = frame_ns // 2
        if not self.locked():
            self.counters.no_signal += 1
            self._was_unlocked = True
            return
        sequence = self.sequence
        self.sequence += 1
        self.counters.frames += 1
        alternate = self.fmt.field == v.FIELD_ALTERNATE
        if not self.queued:
            self.counters.dropped += 1
            return
        first = self.queued.pop(0)
        half = self.exposure_s / 2
        t_first = self.world_time(start_ns - round(half * 1e9))
        t_second = self.world_time(start_ns + field_ns - round(half * 1e9))
        fmt, generation = self.fmt, self.generation
        # rendering runs beside the request loop (the kernel answers QBUF while DMA runs)
        fields = compute(lambda: self.producer.fields(n, t_first, t_second, fmt))
        if self.generation != generation:
            return          # streaming stopped, or the buffers changed, while rendering
        flags = v.BUF_FLAG_TIMESTAMP_MONOTONIC | v.BUF_FLAG_TSTAMP_SRC_EOF
        if self._was_unlocked:
            flags |= v.BUF_FLAG_ERROR
            self._was_unlocked = False
        if fields is None:       # the decoder lost lock inside the frame
            self.queued.insert(0, first)
            self._was_unlocked = True
            return
        top_first = self.signal_standard.top_field_first
        parity = (v.FIELD_TOP, v.FIELD_BOTTOM) if top_first else (v.FIELD_BOTTOM, v.FIELD_TOP)

        def due(mono_ns: int) -> bool:
            """Wait for ``mono_ns``; True if the same stream still runs then."""
            return wait_until(mono_ns) and self.generation == generation

        if alternate:
            self._fill(first, fields[0])
            if not due(start_ns + field_ns):
                return
            send(self._event(first, fields[0].nbytes, sequence, start_ns + field_ns, flags,
                             parity[0]))
            second = self.queued.pop(0) if self.queued else None
            if second is None:
                self.counters.dropped += 1
                return
            self._fill(second, fields[1])
            if due(start_ns + frame_ns):
                send(self._event(second, fields[1].nbytes, sequence, start_ns + frame_ns,
                                 flags, parity[1]))
            return
        layout = self._layout(fields, parity)
        self._fill(first, layout)
        if due(start_ns + frame_ns):
            send(self._event(first, layout.nbytes, sequence, start_ns + frame_ns, flags,
                             self.fmt.field))

    def _layout(self, fields: tuple[np.ndarray, np.ndarray],
                parity: tuple[int, int]) -> np.ndarray:
        """The buffer content for the format's field mode (fields in transmission order)."""
        by_parity = dict(zip(parity, fields, strict=True))
        top, bottom = by_parity[v.FIELD_TOP], by_parity[v.FIELD_BOTTOM]
        mode = self.fmt.field
        if mode == v.FIELD_TOP:
            return top
        if mode == v.FIELD_BOTTOM:
            return bottom
        if mode == v.FIELD_SEQ_TB:
            return np.concatenate([top, bottom])
        if mode == v.FIELD_SEQ_BT:
            return np.concatenate([bottom, top])
        frame = np.empty((2 * top.shape[0], top.shape[1]), np.uint8)
        frame[0::2], frame[1::2] = top, bottom   # INTERLACED(_TB/_BT): top lines are rows 0, 2..
        return frame

    def _fill(self, index: int, data: np.ndarray) -> None:
        assert self.memory is not None
        start = index * self.length
        raw = np.ascontiguousarray(data).reshape(-1)
        self.memory[start:start + raw.nbytes] = raw.tobytes()

    def _event(self, index: int, nbytes: int, sequence: int, eof_ns: int, flags: int,
               field: int) -> dict[str, Any]:
        self.counters.delivered += 1
        return {"ev": "buf", "index": index, "bytesused": nbytes, "sequence": sequence,
                "ts_ns": eof_ns, "flags": flags, "field": field}


class _Errno(Exception):
    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


class GrabberServer(threading.Thread):
    """Serves one :class:`GrabberDevice` on a Unix socket, one client at a time.

    Any number of clients may open the device (as with V4L2); the one that requests buffers
    owns the queue until it frees them or goes, and the others get EBUSY for buffer and
    streaming requests (and for format changes while buffers exist). The device's frame
    clock runs in this thread: rendering happens here, so a frame that takes longer than
    its period delays the next (counted, as a real decoder's missed frames would be).
    """

    def __init__(self, path: str, device: GrabberDevice) -> None:
        super().__init__(name=f"twin-grabber-{os.path.basename(path)}", daemon=True)
        self.path = path
        self.device = device
        self.stop_event = threading.Event()
        self._listener: socket.socket | None = None
        self._bind()
        self._replug_at: float | None = None
        self._clients: list[socket.socket] = []
        self._owner: socket.socket | None = None
        self._pool = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix=f"twin-render-{os.path.basename(path)}")
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._lock = threading.Lock()
        self._commands: list[Callable[[], None]] = []

    # faults and controls arrive from other threads; they run in the server thread
    def call_soon(self, command: Callable[[], None]) -> None:
        with self._lock:
            self._commands.append(command)

    def _bind(self) -> None:
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        listener.bind(self.path)
        listener.listen(2)
        self._listener = listener

    def _unbind(self) -> None:
        if self._listener is not None:
            self._listener.close()
            self._listener = None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    def unplug(self, replug_after_s: float | None = None) -> None:
        """The grabber's cable is pulled: the client loses the device and the node goes
        away (opens fail with ENOENT) until :meth:`replug` or ``replug_after_s``."""
        def pull() -> None:
            for sock in list(self._clients):
                self._drop_client(sock)
            self._unbind()
            self._replug_at = (None if replug_after_s is None
                               else time.monotonic() + replug_after_s)
        self.call_soon(pull)

    def replug(self) -> None:
        def plug() -> None:
            self._replug_at = None
            if self._listener is None:
                self._bind()
        self.call_soon(plug)

    def run(self) -> None:
        try:
            warm_up = getattr(self.device.producer, "warm_up", None)
            if warm_up is not None:      # textures and rays once, before anyone streams
                self._compute(warm_up)
            while not self.stop_event.is_set():
                self._run_commands()
                due = self.device.next_event_ns()
                timeout = 0.1 if due is None else max(0.0, (due - time.monotonic_ns()) / 1e9)
                self._serve(min(timeout, 0.1))
                due = self.device.next_event_ns()
                if due is not None and time.monotonic_ns() >= due:
                    self.device.run_frame(self._send_event, self._wait_until, self._compute)
        except Exception:   # the twin must never die silently
            log.exception("grabber twin %s failed", self.path)
            raise
        finally:
            for sock in list(self._clients):
                self._drop_client(sock)
            self._release()

    def _release(self) -> None:
        """Close the node, the render thread and the wake pipe (once)."""
        self._unbind()
        self._pool.shutdown(wait=True)
        if self._wake_r >= 0:
            os.close(self._wake_r)
            os.close(self._wake_w)
            self._wake_r = self._wake_w = -1

    def _run_commands(self) -> None:
        if self._replug_at is not None and time.monotonic() >= self._replug_at:
            self._replug_at = None
            self._bind()
        with self._lock:
            commands, self._commands = self._commands, []
        for command in commands:
            command()

    def _compute(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on the render thread, serving requests until it is done."""
        future = self._pool.submit(fn)
        future.add_done_callback(lambda _f: os.write(self._wake_w, b"."))
        while not future.done():
            self._serve(1.0)
            if self.stop_event.is_set():
                break
        with contextlib.suppress(BlockingIOError):
            os.read(self._wake_r, 64)
        return future.result()

    def _wait_until(self, mono_ns: int) -> bool:
        """Serve requests until ``mono_ns``; False if the client went or streaming stopped."""
        while True:
            left = (mono_ns - time.monotonic_ns()) / 1e9
            if left <= 0:
                return self.device.streaming and self._owner is not None
            self._serve(left)
            if self.stop_event.is_set() or not self.device.streaming:
                return False

    def _serve(self, timeout_s: float) -> None:
        sockets: list[Any] = [*self._clients, self._wake_r]
        if self._listener is not None:
            sockets.append(self._listener)
        ready, _, _ = select.select(sockets, [], [], timeout_s)
        for sock in ready:
            if sock is self._listener:
                conn, _ = sock.accept()
                self._clients.append(conn)
            elif sock is self._wake_r:
                with contextlib.suppress(BlockingIOError):
                    os.read(self._wake_r, 64)
            elif sock in self._clients:
                self._request(sock)

    def _request(self, sock: socket.socket) -> None:
        try:
            data = sock.recv(MAX_PACKET)
        except OSError:
            data = b""
        if not data:
            self._drop_client(sock)
            return
        fd = None
        try:
            message = unpack(data)
            op = str(message.get("op"))
            if op in QUEUE_OPS and self._owner is not None and sock is not self._owner:
                raise _Errno("EBUSY", "another client owns the buffers")
            reply, fd = self.device.ioctl(op, message)
            if op == "reqbufs":
                self._owner = sock if self.device.count else None
            reply = {"ok": True, **reply}
        except _Errno as exc:
            reply = {"ok": False, "errno": exc.code, "message": str(exc)}
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "errno": "EINVAL", "message": f"bad request: {exc}"}
        try:
            if fd is None:
                sock.send(pack(reply))
            else:
                socket.send_fds(sock, [pack(reply)], [fd])
        except OSError:
            self._drop_client(sock)

    def _send_event(self, event: dict[str, Any]) -> None:
        owner = self._owner
        if owner is None:
            return
        try:
            owner.send(pack(event))
        except OSError:
            self._drop_client(owner)

    def _drop_client(self, sock: socket.socket) -> None:
        if sock in self._clients:
            self._clients.remove(sock)
        sock.close()
        if sock is self._owner:
            self._owner = None
            self.device.free()

    def close(self) -> None:
        self.stop_event.set()
        if self.is_alive():
            self.join(timeout=5)
        else:
            self._release()
