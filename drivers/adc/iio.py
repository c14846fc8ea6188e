"""Linux IIO backend: one-shot reads through sysfs, buffered capture through ``/dev/iio:deviceN``.

The kernel driver owns the converter (bus, timing, gain). :class:`IioAdc` composes the two
halves of the IIO interface: the device's sysfs attributes (:mod:`drivers.adc.iio_sysfs`:
finding the device, scales, rates, the ``_raw`` of a one-shot read, the buffer's trigger,
scan elements, length and enable) and the scan codec (:mod:`drivers.adc.iio_scan`).

Buffered capture (``Documentation/iio/iio_devbuf.rst``) reads packed scans from
``/dev/iio:deviceN``; the scan element types and the layout of a scan (alignment, padding,
the timestamp element) are :mod:`drivers.adc.iio_scan`'s, which decodes them. Units: volts
[V], stamps CLOCK_MONOTONIC nanoseconds.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from drivers.adc.base import AdcSample, ChannelScale
from drivers.adc.iio_scan import (
    ColumnDecoder,
    ScanElement,
    ScanLayout,
    ScanType,
    parse_scan_type,
)
from drivers.adc.iio_sysfs import (
    IIO_ROOT,
    UNKNOWN_RAW_MAX,
    UNKNOWN_RAW_MIN,
    BufferAttrs,
    IioDeviceDir,
    RawFile,
    errno_error,
    find_device,
)
from drivers.errors import DeviceNotFound, DriverError, TransportError

__all__ = [     # also the codec's and sysfs names, which other modules import from here
    "DEFAULT_BUFFER_LENGTH", "DEV_DIR", "IIO_ROOT", "READ_SCANS", "UNKNOWN_RAW_MAX",
    "UNKNOWN_RAW_MIN", "ColumnDecoder", "IioAdc", "ScanElement", "ScanLayout", "ScanType",
    "errno_error", "find_device", "parse_scan_type",
]

DEV_DIR = "/dev"
DEFAULT_BUFFER_LENGTH = 1024   # scans the kernel buffer holds (> 1 s at 860 SPS)
READ_SCANS = 64                # scans asked for per read of the character device

# current_timestamp_clock names -> the clock that can be compared with CLOCK_MONOTONIC
_CLOCKS = {
    name: clock_id
    for name, clock_id in (
        ("realtime", time.CLOCK_REALTIME),
        ("monotonic", time.CLOCK_MONOTONIC),
        ("monotonic_raw", getattr(time, "CLOCK_MONOTONIC_RAW", None)),
        ("boottime", getattr(time, "CLOCK_BOOTTIME", None)),
        ("tai", getattr(time, "CLOCK_TAI", None)),
    )
    if clock_id is not None
}


def _clock_offset(clock_id: int) -> int:
    """``clock_id`` minus CLOCK_MONOTONIC now [ns] (0 for monotonic itself): the same instant
    on both clocks, to within the two calls (a clock step between conversion and now shifts
    the stamps: hence a capture asks for monotonic)."""
    if clock_id == time.CLOCK_MONOTONIC:
        return 0
    return time.clock_gettime_ns(clock_id) - time.monotonic_ns()


def _spaced_stamps(n: int, read_ns: int, rate_sps: float) -> list[int]:
    """Stamps for ``n`` scans without a timestamp element: one period apart, the last at the
    read."""
    period_ns = 1e9 / rate_sps
    return [read_ns - round((n - 1 - i) * period_ns) for i in range(n)]


# --- the backend ----------------------------------------------------------------------------


@dataclass
class _Stream:
    fd: int
    char_device: str
    buffer: BufferAttrs
    layout: ScanLayout
    channels: tuple[str, ...]
    rate_sps: float
    clock: str | None            # current_timestamp_clock, None without a timestamp element
    columns: ColumnDecoder | None   # the layout's decoder for read_scans; None: a repeat
    channel_columns: tuple[int, ...]    # where each stream channel sits in the decoded
    stamp_column: int | None     # where the timestamp sits; None: no timestamp element
    pending: bytes = field(default=b"")


def watermark_scans(rate_sps: float, length: int, watermark_s: float) -> int:
    """``buffer0/watermark`` for a capture at ``rate_sps``: ``watermark_s`` of scans, at
    least 1 and at most the buffer's ``length`` (the kernel refuses more)."""
    return max(1, min(length, int(rate_sps * watermark_s)))


class IioAdc:
    """A converter behind a Linux IIO driver (AdcBackend and StreamingAdc).

    ``device`` is the IIO name ("ads1015", "mcp3008") or ``iio:deviceN``; it is looked up on
    every :meth:`open`, since N changes when a device goes away and comes back.
    ``sampling_frequency`` [Hz], when given, is written to every channel at open (it must be
    one of the driver's available values). ``trigger`` names the trigger a buffered capture
    uses (e.g. an hrtimer trigger); a triggered-buffer driver like ti-ads1015 refuses to start
    without one. ``bits`` gives the code range (unsigned, ``0 .. 2**bits - 1``) of a driver
    without scan elements (mcp320x): IIO says the width only through ``scan_elements``; when
    neither is known nothing is called saturated. ``buffer_length`` [scans] sizes the kernel
    buffer of a capture.

    Scales and offsets are read at open: reopen after changing a gain behind our back.
    """

    def __init__(self, device: str, iio_root: str = IIO_ROOT, dev_dir: str = DEV_DIR,
                 sampling_frequency: float | None = None, trigger: str = "",
                 bits: int | None = None, buffer_length: int = DEFAULT_BUFFER_LENGTH) -> None:
        if bits is not None and not 1 <= bits <= 62:
            raise ValueError(f"bits must be 1..62, got {bits}")
        if buffer_length < 1:
            raise ValueError(f"buffer_length must be at least 1 scan, got {buffer_length}")
        self.device = device
        self.iio_root = iio_root
        self.dev_dir = dev_dir
        self.sampling_frequency = sampling_frequency
        self.trigger = trigger
        self.bits = bits
        self.buffer_length = buffer_length
        self.description = f"IIO {device} in {iio_root}"
        self.max_rate_sps = 0.0
        self._dir: IioDeviceDir | None = None
        self._channels: tuple[str, ...] = ()
        self._scales: dict[str, ChannelScale] = {}
        self._raws: dict[str, tuple[RawFile, ChannelScale]] = {}
        self._stream: _Stream | None = None

    # -- one-shot ------------------------------------------------------------------------

    def open(self) -> None:
        """Find the device, set the sampling frequency, read channels and scales."""
        self.close()
        device_dir = IioDeviceDir(find_device(self.device, self.iio_root), self.iio_root)
        channels = device_dir.channels()
        self._dir = device_dir
        try:
            self._channels = channels
            if self.sampling_frequency is not None:
                device_dir.set_rate(channels, self.sampling_frequency)
            self.max_rate_sps = device_dir.read_rate(channels)
            self._scales = {ch: device_dir.read_scale(ch, self.bits) for ch in channels}
            name = device_dir.name()
        except BaseException:
            self._dir = None
            raise
        self.description = (f"IIO {name} ({os.path.basename(device_dir.path)}) in "
                            f"{self.iio_root}")

    def close(self) -> None:
        with contextlib.suppress(DriverError):
            self.stop_stream()
        raws, self._raws = self._raws, {}
        for raw, _ in raws.values():
            raw.close()
        self._dir = None

    def channels(self) -> tuple[str, ...]:
        return self._channels

    def scale(self, channel: str) -> ChannelScale:
        self._require_dir()
        try:
            return self._scales[channel]
        except KeyError:
            raise ValueError(f"{self.description}: no channel {channel!r}; it has "
                             f"{', '.join(self._channels)}") from None

    def read(self, channel: str) -> AdcSample:
        """One conversion: read ``in_<channel>_raw``, stamped when the read returned."""
        opened = self._raws.get(channel)
        if opened is None:
            scale = self.scale(channel)
            opened = self._raws[channel] = (self._require_dir().raw_file(channel), scale)
        raw, scale = opened
        code, stamp = raw.read_code()
        return scale.sample(channel, code, stamp)

    # -- buffered capture ------------------------------------------------------------------

    def start_stream(self, channels: tuple[str, ...], rate_sps: float,
                     watermark_s: float = 0.0) -> None:
        """Capture ``channels`` continuously, in the order iio_devbuf.rst gives: disable a
        buffer left enabled (the kernel refuses trigger and element changes with EBUSY while
        it runs), set the trigger, the rate, the scan elements, the length and the clock,
        enable last, then open the character device.

        ``watermark_s``: the scans a poll() waits for, as a time (:func:`watermark_scans`;
        0: one scan, the kernel's default; :data:`drivers.adc.base.WATERMARK_S` for a
        poll-driven reader).
        ``rate_sps`` is written as the channels' sampling frequency when the device has one
        (it must be an available value) and as the trigger's ``sampling_frequency`` when the
        trigger has one (an hrtimer trigger); it also spaces the stamps of a scan without a
        timestamp. Timestamps are switched to CLOCK_MONOTONIC (IIO's default is
        CLOCK_REALTIME, which steps with NTP).
        """
        device_dir = self._require_dir()
        self.stop_stream()
        channels = tuple(channels)
        for channel in channels:
            self.scale(channel)
        if not channels or len(set(channels)) != len(channels):
            raise ValueError(f"stream channels must be distinct and not empty: {channels}")
        if not rate_sps > 0:
            raise ValueError(f"rate_sps must be positive, got {rate_sps}")
        buffer = device_dir.buffer()
        try:
            if buffer.enabled():
                buffer.enable(False)            # left running: trigger and elements are locked
            if self.trigger:
                device_dir.set_trigger(self.trigger, rate_sps)
            if any(device_dir.find_attr(ch, "sampling_frequency") for ch in channels):
                device_dir.set_rate(channels, rate_sps)
                self.max_rate_sps = device_dir.read_rate(self._channels)
            layout = buffer.enable_elements(channels)
            buffer.set_length(self.buffer_length)
            buffer.set_watermark(watermark_scans(rate_sps, self.buffer_length,
                                                 watermark_s))
            clock = None
            if any(e.name == "timestamp" for e in layout.elements):
                clock = device_dir.set_clock()
            buffer.enable(True)
            char_device = os.path.join(self.dev_dir, os.path.basename(device_dir.path))
            try:
                fd = os.open(char_device, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
            except OSError as exc:
                raise errno_error(char_device, exc) from exc
        except BaseException:
            with contextlib.suppress(DriverError, ValueError):
                buffer.enable(False)
            raise
        names = [e.name for e in layout.elements]
        self._stream = _Stream(fd, char_device, buffer, layout, channels, float(rate_sps),
                               clock, layout.column_decoder(),
                               tuple(names.index(ch) for ch in channels),
                               names.index("timestamp") if "timestamp" in names else None)

    def read_stream(self, timeout_s: float) -> list[AdcSample]:
        """The samples captured since the last call, oldest first, scan by scan (each scan
        gives one sample per stream channel, in the order given); [] when none arrived
        within ``timeout_s``. DeviceNotFound when the device went away; TransportError when
        the buffer was switched off behind our back."""
        stream, buffer, read_ns = self._read_chunk(timeout_s)
        if not buffer:
            if timeout_s <= 0:
                self._check_enabled(stream)
            return []
        values, used = stream.layout.decode(buffer)
        stream.pending = buffer[used:]
        return self._samples(stream, values, read_ns)

    def read_scans(self, timeout_s: float) -> tuple[Sequence[int], list[Sequence[int]]]:
        """The scans captured since the last call as ``(stamps, columns)``: stamps in
        CLOCK_MONOTONIC ns, one column of codes per stream channel in the stream's order
        (scale them with :meth:`scale`). For a session that reads a few scans at a time: no
        numpy call and no :class:`AdcSample` per value. Errors as :meth:`read_stream`, except
        that a non-blocking call (``timeout_s`` 0) that finds nothing does not look at the
        buffer's ``enable``: call :meth:`check_stream` when scans stop coming."""
        stream = self._stream
        if stream is not None and stream.columns is None:
            raise ValueError(f"{stream.char_device}: an element repeats: use read_stream")
        stream, buffer, read_ns = self._read_chunk(timeout_s)
        assert stream.columns is not None
        if not buffer:
            return (), []
        decoded, used = stream.columns.decode(buffer)
        stream.pending = buffer[used:]
        if not used:
            return (), []
        codes = [decoded[i] for i in stream.channel_columns]
        k = stream.stamp_column
        clock_id = _CLOCKS.get(stream.clock) if stream.clock else None
        if k is not None and clock_id is not None:
            offset = _clock_offset(clock_id)
            return (decoded[k] if offset == 0 else [t - offset for t in decoded[k]]), codes
        return _spaced_stamps(len(decoded[0]), read_ns, stream.rate_sps), codes

    def stream_stamped(self) -> bool:
        """Whether the running stream's scans carry the kernel's timestamp on a clock we can
        turn into CLOCK_MONOTONIC (else their stamps are made up from the read's time)."""
        stream = self._stream
        return (stream is not None and stream.stamp_column is not None
                and stream.clock is not None and stream.clock in _CLOCKS)

    def check_stream(self) -> None:
        """TransportError when the buffer was switched off behind our back."""
        if self._stream is None:
            raise TransportError(f"{self.description}: no stream running")
        self._check_enabled(self._stream)

    def _read_chunk(self, timeout_s: float) -> tuple[_Stream, bytes, int]:
        """Wait up to ``timeout_s`` for the character device; (stream, what is pending plus
        what was read, when the read returned); the bytes are empty when nothing came."""
        stream = self._stream
        if stream is None:
            raise TransportError(f"{self.description}: no stream running")
        if timeout_s > 0:
            ready, _, _ = select.select([stream.fd], [], [], timeout_s)
            if not ready:
                self._check_enabled(stream)
                return stream, b"", 0
        try:
            data = os.read(stream.fd, READ_SCANS * stream.layout.scan_bytes)
        except BlockingIOError:
            return stream, b"", 0
        except OSError as exc:
            if exc.errno == errno.ENODEV:
                raise DeviceNotFound(f"{stream.char_device}: IIO device went away") from exc
            raise TransportError(f"{stream.char_device}: {exc.strerror}") from exc
        read_ns = time.monotonic_ns()
        if not data:
            raise DeviceNotFound(f"{stream.char_device}: end of file: IIO device went away")
        return stream, stream.pending + data if stream.pending else data, read_ns

    def stop_stream(self) -> None:
        """Disable the buffer, discard what is left of the capture and close the character
        device (no-op when not streaming).

        The kernel resets its kfifo on the next enable anyway; discarding here also keeps a
        FIFO standing in for the device (which nobody can reset before a quick restart's
        first read) from handing this capture's scans to the next one.
        """
        stream, self._stream = self._stream, None
        if stream is None:
            return
        try:
            with contextlib.suppress(DeviceNotFound):
                stream.buffer.enable(False)
            with contextlib.suppress(OSError):
                for _ in range(1000):           # bounded: a writer may still be going
                    if not os.read(stream.fd, 65536):
                        break
        finally:
            os.close(stream.fd)

    # -- helpers ---------------------------------------------------------------------------

    def _require_dir(self) -> IioDeviceDir:
        if self._dir is None:
            raise TransportError(f"{self.description}: not open")
        return self._dir

    def _check_enabled(self, stream: _Stream) -> None:
        if not stream.buffer.enabled():
            raise TransportError(f"{stream.buffer.enable_path}: the buffer was switched off "
                                 "behind our back (the driver refused the scan, e.g. "
                                 "ti-ads1015 buffers one channel at a time; a triggered "
                                 "buffer without its trigger; or another process)")

    def _samples(self, stream: _Stream, values: dict[str, np.ndarray],
                 read_ns: int) -> list[AdcSample]:
        n = len(values[stream.channels[0]])
        if n == 0:
            return []
        clock_id = _CLOCKS.get(stream.clock) if stream.clock else None
        if clock_id is not None:
            stamps = (values["timestamp"] - _clock_offset(clock_id)).tolist()
        else:
            stamps = _spaced_stamps(n, read_ns, stream.rate_sps)
        columns = [(ch, self._scales[ch], values[ch].tolist()) for ch in stream.channels]
        return [scale.sample(ch, codes[i], stamps[i])
                for i in range(n) for ch, scale, codes in columns]
