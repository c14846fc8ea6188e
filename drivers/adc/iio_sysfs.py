"""Linux IIO attribute I/O: the sysfs files of a converter's kernel driver, read and written.

The kernel driver owns the converter (bus, timing, gain); its attributes
(``Documentation/ABI/testing/sysfs-bus-iio``) are text, read here each with a fresh open
(sysfs regenerates the text on every open), except the ``_raw`` value of a one-shot read
(:class:`RawFile`). Writes are one ``write`` of the value and a newline, as ``echo`` does::

    iio:deviceN/name                         the driver's name ("ads1015", also for an ADS1115)
    iio:deviceN/in_voltage0_raw              code of input 0 against ground
    iio:deviceN/in_voltage0-voltage1_raw     code of input 0 against input 1
    iio:deviceN/in_voltage0_scale            mV per code for this channel, or shared:
                in_voltage_scale             (single-ended), in_voltage-voltage_scale (diff.)
    iio:deviceN/in_voltage0_offset           codes added before scaling (absent: 0)
    iio:deviceN/in_voltage0_sampling_frequency   Hz, per channel (ti-ads1015), or one
                sampling_frequency           for the device; ``<attr>_available`` (or the
                                             device's ``sampling_frequency_available``) lists
                                             the values the driver accepts
    iio:deviceN/current_timestamp_clock      clock of buffered timestamps (default "realtime")
    iio:deviceN/trigger/current_trigger      the trigger that paces a triggered buffer
    iio:deviceN/buffer0/{length,enable}      buffer size [scans] and on/off (before 5.11: buffer/)
    iio:deviceN/scan_elements/in_<ch>_{en,index,type}   what a scan holds (since 5.11 also
                                                        in buffer0/)
    triggerM/{name,sampling_frequency}       a trigger, e.g. an hrtimer one [Hz]

Volts = (raw + offset) * scale / 1000: IIO scales voltages in millivolts. A failed open, read
or write becomes a driver error (:func:`errno_error`); text that does not parse is a
ProtocolError naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import re
import stat
import time

from drivers.adc.base import ChannelScale, parse_channel
from drivers.adc.iio_scan import ScanLayout, ScanType, parse_scan_type
from drivers.errors import DeviceNotFound, DriverError, ProtocolError, TransportError

IIO_ROOT = "/sys/bus/iio/devices"
UNKNOWN_RAW_MIN = -(2**63)     # code range when neither the scan type nor ``bits`` says:
UNKNOWN_RAW_MAX = 2**63 - 1    # nothing is ever reported saturated

_RAW_RE = re.compile(r"^in_(voltage\d+(?:-voltage\d+)?)_raw$")
_EN_RE = re.compile(r"^in_(.+)_en$")
_DEVICE_RE = re.compile(r"^iio:device(\d+)$")
_TRIGGER_RE = re.compile(r"^trigger(\d+)$")


# --- files ----------------------------------------------------------------------------------


def errno_error(path: str, exc: OSError, written: str | None = None) -> Exception:
    """The driver error for a failed read (or write of ``written``) of an IIO file."""
    code = exc.errno
    reason = exc.strerror or str(exc)
    if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
        return DeviceNotFound(f"{path}: {reason} (the IIO device went away?)")
    if code == errno.EBUSY:
        return TransportError(f"{path}: device busy: a buffered capture is running (IIO "
                              "refuses one-shot reads and reconfiguration while a buffer is "
                              "enabled) or another process holds it")
    if code == errno.EINVAL and written is not None:
        return ValueError(f"{path}: the driver refused {written.strip()!r} (EINVAL)")
    if code == errno.EACCES:
        return TransportError(f"{path}: permission denied (a udev rule must give the daemon's "
                              "user access to the IIO attributes)")
    return TransportError(f"{path}: {reason}")


def read_attr(path: str) -> str:
    """The text of one attribute, from a fresh open (sysfs regenerates it on each open)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            data = os.read(fd, 4096)
        finally:
            os.close(fd)
    except OSError as exc:
        raise errno_error(path, exc) from exc
    return data.decode("ascii", "replace")


def write_attr(path: str, value: str) -> None:
    """Write one attribute (as ``echo value > path`` does); it must already exist."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_TRUNC | os.O_CLOEXEC)
        try:
            os.write(fd, f"{value}\n".encode("ascii"))
        finally:
            os.close(fd)
    except OSError as exc:
        raise errno_error(path, exc, written=value) from exc


def parse_int(path: str, text: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise ProtocolError(f"{path}: {text!r} is not an integer") from None


def parse_float(path: str, text: str) -> float:
    try:
        return float(text.strip())
    except ValueError:
        raise ProtocolError(f"{path}: {text!r} is not a number") from None


def attr_names(channel: str, attr: str) -> list[str]:
    """Where IIO puts ``attr`` of ``channel``: separate, shared by type, by direction, by all."""
    kind = "voltage-voltage" if "-" in channel else "voltage"
    return [f"in_{channel}_{attr}", f"in_{kind}_{attr}", f"in_{attr}", attr]


def available_ok(rate: float, text: str) -> tuple[bool, str]:
    """Whether ``rate`` is in an ``_available`` list ("8 16 32") or range ("[min step max]");
    also the text to write for it."""
    if text.strip().startswith("["):
        low, _step, high = (float(v) for v in text.strip("[] \n").split())
        return low <= rate <= high, f"{rate:g}"
    for item in text.split():
        with contextlib.suppress(ValueError):
            if math.isclose(float(item), rate, rel_tol=1e-9, abs_tol=1e-9):
                return True, item
    return False, f"{rate:g}"


def trigger_rate_text(rate_sps: float) -> str:
    """A rate [Hz] as iio-trig-hrtimer parses it: fixed point, at most 3 decimals, no exponent
    (integers only before Linux 5.13)."""
    return f"{rate_sps:.3f}".rstrip("0").rstrip(".")


# --- devices --------------------------------------------------------------------------------


def named_entries(root: str, pattern: re.Pattern[str]) -> list[tuple[str, str]]:
    """``(entry, name)`` for every ``root`` entry matching ``pattern``, by number."""
    try:
        entries = [e for e in os.listdir(root) if pattern.match(e)]
    except OSError:
        return []
    found = []
    for entry in sorted(entries, key=lambda e: int(pattern.match(e).group(1))):
        with contextlib.suppress(DriverError):   # gone while we looked
            found.append((entry, read_attr(os.path.join(root, entry, "name")).strip()))
    return found


def find_device(name_or_dir: str, root: str = IIO_ROOT) -> str:
    """The directory of an IIO device: ``iio:deviceN`` itself, or the first device (lowest N)
    whose ``name`` is ``name_or_dir``. DeviceNotFound lists what there is."""
    if _DEVICE_RE.match(name_or_dir):
        path = os.path.join(root, name_or_dir)
        if os.path.isdir(path):
            return path
    else:
        for entry, name in named_entries(root, _DEVICE_RE):
            if name == name_or_dir:
                return os.path.join(root, entry)
    if not os.path.isdir(root):
        raise DeviceNotFound(f"no IIO device {name_or_dir!r}: {root} does not exist "
                             "(no IIO driver loaded?)")
    found = ", ".join(f"{e} ({n})" for e, n in named_entries(root, _DEVICE_RE)) or "none"
    raise DeviceNotFound(f"no IIO device {name_or_dir!r} in {root}; found: {found} "
                         "(driver not bound, or device-tree overlay missing?)")


def _channel_order(channel: str) -> tuple[int, int, int]:
    positive, negative = parse_channel(channel)
    return (0, positive, -1) if negative is None else (1, positive, negative)


class RawFile:
    """A channel's ``in_<ch>_raw`` as a one-shot read uses it.

    The file stays open from the first read to :meth:`close`, and each read is one ``pread``
    at offset 0, which makes sysfs call the driver's ``read_raw`` again (a conversion), as a
    fresh open would, for a third of the system calls. A ``_raw`` that cannot be re-read (a
    FIFO, as the twin's are: the open is its read request) is opened afresh for every read.
    """

    __slots__ = ("fd", "path")

    def __init__(self, path: str) -> None:
        self.path = path
        self.fd = -1            # held open and re-read with pread; -1: opened per read
        try:
            if not stat.S_ISFIFO(os.stat(path).st_mode):
                self.fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError as exc:
            raise errno_error(path, exc) from exc

    def read_code(self) -> tuple[int, int]:
        """One conversion: ``(code, CLOCK_MONOTONIC ns when the read returned)``."""
        while True:
            try:
                data = os.pread(self.fd, 4096, 0) if self.fd >= 0 else self._read_fresh()
                break
            except OSError as exc:
                if exc.errno != errno.ESPIPE:
                    raise errno_error(self.path, exc) from exc
                os.close(self.fd)               # not seekable after all: open per read
                self.fd = -1
        stamp = time.monotonic_ns()
        try:
            return int(data), stamp
        except ValueError:
            if not data:
                # the kernel says EBUSY while a buffered capture runs; a twin can only go
                # silent
                raise TransportError(f"{self.path}: no value (device busy: a buffered "
                                     "capture running?)") from None
            raise ProtocolError(f"{self.path}: {data.decode('ascii', 'replace')!r} is not an "
                                "integer") from None

    def _read_fresh(self) -> bytes:
        """One read from a fresh open: for a file that cannot be re-read (a FIFO)."""
        fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            return os.read(fd, 4096)
        finally:
            os.close(fd)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class BufferAttrs:
    """A device's buffer: ``buffer0/`` (5.11+) or the legacy ``buffer/`` for ``length`` and
    ``enable``, and the scan elements in ``scan_elements/`` (kept for buffer 0) or
    ``buffer0/``."""

    def __init__(self, device_path: str) -> None:
        buffer_dir = next((os.path.join(device_path, d) for d in ("buffer0", "buffer")
                           if os.path.isdir(os.path.join(device_path, d))), None)
        if buffer_dir is None:
            raise ValueError(f"{device_path}: the driver has no buffered capture (no "
                             "buffer0/)")
        legacy = os.path.join(device_path, "scan_elements")
        self.scan_dir = legacy if os.path.isdir(legacy) else buffer_dir
        self.enable_path = os.path.join(buffer_dir, "enable")
        self.length_path = os.path.join(buffer_dir, "length")
        self.watermark_path = os.path.join(buffer_dir, "watermark")

    def enabled(self) -> bool:
        return read_attr(self.enable_path).strip() != "0"

    def enable(self, on: bool) -> None:
        write_attr(self.enable_path, "1" if on else "0")

    def set_length(self, scans: int) -> None:
        write_attr(self.length_path, str(scans))

    def set_watermark(self, scans: int) -> None:
        """Wake a poll()ing reader at ``scans`` queued scans; a buffer without the attribute
        (before Linux 4.2, or the legacy ``buffer/``) is left as it is."""
        if os.path.exists(self.watermark_path):
            write_attr(self.watermark_path, str(scans))

    def enable_elements(self, channels: tuple[str, ...]) -> ScanLayout:
        """Switch scan elements: the others off first (a one-channel driver refuses a second
        one), then ours and the timestamp on. Returns the resulting layout."""
        scan_dir = self.scan_dir
        try:
            names = sorted(m.group(1) for m in map(_EN_RE.match, os.listdir(scan_dir)) if m)
        except OSError as exc:
            raise errno_error(scan_dir, exc) from exc
        missing = [ch for ch in channels if ch not in names]
        if missing:
            raise ValueError(f"{scan_dir}: {', '.join(missing)} cannot be buffered "
                             f"(scan elements: {', '.join(names)})")
        wanted = [*channels, "timestamp"]
        for name in names:
            if name not in wanted:
                write_attr(os.path.join(scan_dir, f"in_{name}_en"), "0")
        elements = []
        for name in (n for n in wanted if n in names):
            prefix = os.path.join(scan_dir, f"in_{name}")
            write_attr(f"{prefix}_en", "1")
            index = parse_int(f"{prefix}_index", read_attr(f"{prefix}_index"))
            try:
                scan_type = parse_scan_type(read_attr(f"{prefix}_type"))
            except ValueError as exc:
                raise ProtocolError(f"{prefix}_type: {exc}") from None
            elements.append((name, index, scan_type))
        return ScanLayout(elements)


class IioDeviceDir:
    """The attributes of one device directory ``<iio_root>/iio:deviceN``."""

    def __init__(self, path: str, iio_root: str = IIO_ROOT) -> None:
        self.path = path
        self.iio_root = iio_root

    def name(self) -> str:
        return read_attr(os.path.join(self.path, "name")).strip()

    def channels(self) -> tuple[str, ...]:
        """The voltage channels with a ``_raw``: single-ended first, by input number."""
        try:
            entries = os.listdir(self.path)
        except OSError as exc:
            raise errno_error(self.path, exc) from exc
        channels = sorted((m.group(1) for m in map(_RAW_RE.match, entries) if m),
                          key=_channel_order)
        if not channels:
            raise ProtocolError(f"{self.path}: no in_voltage*_raw channels (not an ADC?)")
        return tuple(channels)

    def raw_file(self, channel: str) -> RawFile:
        return RawFile(os.path.join(self.path, f"in_{channel}_raw"))

    def find_attr(self, channel: str, attr: str) -> str | None:
        """The file of ``attr`` for ``channel`` (its own, or one it shares); None: absent."""
        for name in attr_names(channel, attr):
            candidate = os.path.join(self.path, name)
            if os.path.isfile(candidate):
                return candidate
        return None

    def set_rate(self, channels: tuple[str, ...], rate: float) -> None:
        """Write ``rate`` [Hz] to the channels' sampling frequency; ValueError when the
        device has none or the driver does not list the rate as available."""
        attrs = {ch: self.find_attr(ch, "sampling_frequency") for ch in channels}
        if not any(attrs.values()):
            raise ValueError(f"{self.path}: no sampling_frequency attribute (the driver "
                             "converts on demand or its rate is fixed)")
        for channel, attr in sorted(attrs.items()):
            if attr is None:
                continue
            available = self.find_attr(channel, "sampling_frequency_available")
            text = f"{rate:g}"
            if available is not None:
                allowed = read_attr(available)
                ok, text = available_ok(rate, allowed)
                if not ok:
                    raise ValueError(f"{attr}: {rate:g} Hz is not available; the driver "
                                     f"allows {allowed.strip()}")
            write_attr(attr, text)

    def read_rate(self, channels: tuple[str, ...]) -> float:
        """The slowest channel's sampling frequency [Hz]; inf when the driver converts on
        demand."""
        rates = [parse_float(attr, read_attr(attr))
                 for attr in {self.find_attr(ch, "sampling_frequency") for ch in channels}
                 if attr is not None]
        return min(rates) if rates else math.inf

    def scan_type(self, channel: str) -> ScanType | None:
        """The channel's scan element type; None for a driver without scan elements."""
        for scan_dir in ("scan_elements", "buffer0", "buffer"):
            type_path = os.path.join(self.path, scan_dir, f"in_{channel}_type")
            if os.path.isfile(type_path):
                try:
                    return parse_scan_type(read_attr(type_path))
                except ValueError as exc:
                    raise ProtocolError(f"{type_path}: {exc}") from None
        return None

    def read_scale(self, channel: str, bits: int | None = None) -> ChannelScale:
        """Scale [V per code], offset [codes] and code range of ``channel``: the range from
        its scan type, else unsigned ``bits``, else unknown (nothing saturates)."""
        scale_path = self.find_attr(channel, "scale")
        if scale_path is None:
            raise ProtocolError(f"{self.path}: no scale for {channel} (looked for "
                                f"{', '.join(attr_names(channel, 'scale'))})")
        scale_mv = parse_float(scale_path, read_attr(scale_path))
        offset_path = self.find_attr(channel, "offset")
        offset = 0.0 if offset_path is None else parse_float(offset_path,
                                                             read_attr(offset_path))
        scan_type = self.scan_type(channel)
        if scan_type is not None:
            raw_min, raw_max = scan_type.raw_min, scan_type.raw_max
        elif bits is not None:
            raw_min, raw_max = 0, (1 << bits) - 1
        else:
            raw_min, raw_max = UNKNOWN_RAW_MIN, UNKNOWN_RAW_MAX
        return ChannelScale(scale_mv / 1000.0, offset, raw_min, raw_max)

    def buffer(self) -> BufferAttrs:
        """The device's buffer; ValueError when the driver has none."""
        return BufferAttrs(self.path)

    def set_trigger(self, trigger: str, rate_sps: float) -> None:
        """Make ``trigger`` the device's and, when it has a ``sampling_frequency`` (an hrtimer
        trigger), run it at ``rate_sps`` [Hz]."""
        current = os.path.join(self.path, "trigger", "current_trigger")
        if not os.path.isfile(current):
            raise ValueError(f"{self.path}: the driver takes no trigger (no "
                             "trigger/current_trigger)")
        for entry, name in named_entries(self.iio_root, _TRIGGER_RE):
            rate_path = os.path.join(self.iio_root, entry, "sampling_frequency")
            if name == trigger and os.path.isfile(rate_path):
                write_attr(rate_path, trigger_rate_text(rate_sps))
                break
        write_attr(current, trigger)

    def set_clock(self) -> str:
        """Ask for CLOCK_MONOTONIC stamps; the clock in effect (kernels before 4.10 have no
        current_timestamp_clock and stamp with CLOCK_REALTIME)."""
        clock_path = os.path.join(self.path, "current_timestamp_clock")
        if not os.path.isfile(clock_path):
            return "realtime"
        write_attr(clock_path, "monotonic")
        return read_attr(clock_path).strip()
