"""A fake Linux IIO device: the sysfs tree and ``/dev/iio:deviceN`` a kernel driver makes, live.

Run it against the driver (``drivers.adc.iio.IioAdc``)::

    pins = AnalogInputs()
    pins.connect(0, lambda mono_ns: 1.0)
    with FakeIioDevice(f"{tmp}/iio", f"{tmp}/dev", pins) as fake:
        adc = IioAdc("ads1015", iio_root=fake.root, dev_dir=fake.dev_dir, trigger="hrtimer0")
        adc.open()
        adc.read("voltage0")                      # ~1.0 V

The chip and its kernel driver are a template (:data:`sims.iio.templates.TEMPLATES`: the
modules :mod:`sims.iio.ads1015`, :mod:`sims.iio.mcp3008` and :mod:`sims.iio.ads7950` say
what each registers); this module is the IIO core and sysfs around it. The device directory
``<root>/iio:deviceN`` holds ``name``, ``current_timestamp_clock``, the template's files and
an ``in_<ch>_raw`` per channel (FIFOs converted when read: :mod:`sims.iio.raw_fifo`); a
buffered template adds ``trigger/current_trigger``,
``buffer0/{length,enable,watermark,data_available}`` and the scan elements
``buffer0/in_<ch>_{en,index,type}``, the legacy ``buffer/`` and ``scan_elements/`` being
symlinks to ``buffer0/`` (the kernel shows the same attributes in both places). ``trigger``
names an hrtimer trigger the twin provides as ``<root>/trigger<N>``
(:mod:`sims.iio.hrtimer`).

Written ``_scale``, ``_sampling_frequency`` and ``current_timestamp_clock`` values are picked
up within 50 ms; ``file_rate_hz`` is accepted for compatibility and ignored.

Buffered capture: the twin looks at ``buffer0/enable`` every 5 ms, before every ``_raw``
conversion of a direct-mode driver, and before every scan while capturing (also at its
modification time, so a disable and re-enable between two looks restarts the capture). On
enable it checks what the kernel checks -- a voltage element enabled ("At least one scan
element must be enabled first"), the driver's scan mask (ti-ads1015: exactly one,
``iio_validate_scan_mask_onehot``), for a trigger-paced driver a trigger of that name with a
positive rate, and a trigger set ("Buffer not started: no trigger") -- and refuses by
writing ``enable`` back to 0 and appending the reason to :attr:`FakeIioDevice.errors`.
Accepted, it empties the FIFO (the kfifo is reset on enable) and writes scans in the
kernel's binary format (encoded by :mod:`drivers.adc.iio_scan`, the codec the driver decodes
with, from the same scan types the ``_type`` files show; ti-ads1015's s16, then with the
timestamp 6 pad bytes and the s64 stamp: 16 bytes) to a named FIFO at
``<dev_dir>/iio:deviceN`` (:mod:`sims.iio.kfifo`), when the template has them due, each
converted and stamped at its instant on the selected clock (CLOCK_REALTIME by default, as in
IIO). Scans that do not fit the kfifo are dropped and counted
(:attr:`FakeIioDevice.dropped_scans`); ``data_available`` shows the queued scans.

Faults: :meth:`FakeIioDevice.remove` deletes the device directory and the FIFO (a sysfs read
gets ENOENT, a FIFO reader EOF once drained); :meth:`FakeIioDevice.restore` brings the device
back, possibly under another N, with power-on settings. Pin faults (stuck, unplugged) belong
to :class:`~sims.analog.AnalogInputs`.

Unavoidable deviations (a FIFO cannot fail a read, plain files cannot fail a write):

* a ``_raw`` read of a direct-mode driver during a capture reads nothing (0 bytes, then EOF)
  where the kernel fails it with EBUSY: ``drivers.adc.iio`` then raises TransportError from
  the empty read ("no value (device busy: ...)") instead of from EBUSY; the twin counts these
  reads (:attr:`FakeIioDevice.busy_reads`) and notes them in :attr:`FakeIioDevice.errors`. So
  does a read cut short by :meth:`~FakeIioDevice.remove` (the kernel: the read completes, or
  fails with an I2C error if the chip went with it);
* ``_raw`` is a FIFO, not a regular file (``os.path.isfile`` is False, ``st_size`` 0, no
  seeking); a non-blocking open reads EOF at once; two readers opening the same ``_raw`` in
  the same few microseconds may share one answer (one of them reads nothing), where the
  kernel serves both in turn; a write to ``_raw`` is not refused;
* a refused ``enable``, ``_en``, scale or rate write succeeds and is undone up to 5 ms
  (enable) or 50 ms later instead of failing with EINVAL, so the driver sees the buffer
  switched off rather than an error from its write; a FIFO reader gets EOF rather than ENODEV
  after a removal; any trigger name is accepted; the exclusive open of ``/dev/iio:deviceN``
  (EBUSY for a second reader), the trigger handler's own conversion wait and ``events/``
  (and the EBUSY of a ``_raw`` read of another channel while an event is enabled) are not
  modelled;
* a FIFO wakes its reader at the first byte, where the kernel's poll() waits for
  ``buffer0/watermark`` scans: the twin holds converted scans until that many are queued and
  writes them in one go (each converted and stamped at its own instant; a chip on an absolute
  schedule, the ADS1015, is woken only then, not per scan, and then looks at ``enable`` with
  each batch and at least every 20 ms instead of every 5 ms), so a poll()-driven reader sees
  what it would on a kernel, but a non-blocking read finds none of the held scans where the
  kernel returns what the kfifo holds, and ``data_available`` leaves them out.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable

from drivers.adc.iio_scan import TIMESTAMP_TYPE, ScanLayout
from sims.analog import AnalogInputs
from sims.iio.hrtimer import HrtimerTrigger
from sims.iio.kfifo import CharDevice, kfifo_capacity
from sims.iio.raw_fifo import RawServers, held_open, make_fifos
from sims.iio.template import Capture, Channel
from sims.iio.templates import make_template

POLL_NS = 5_000_000             # how often buffer0/enable is looked at
BATCHED_POLL_NS = 20_000_000    # the same while a capture is woken once per watermark
CONFIG_POLL_NS = 50_000_000     # how often written scale / rate / clock values are picked up
KFIFO_DEFAULT_LENGTH = 2        # iio_kfifo_allocate()

# the clocks current_timestamp_clock accepts, as Python clock ids (coarse = the fine one)
CLOCKS = {
    "realtime": time.CLOCK_REALTIME,
    "monotonic": time.CLOCK_MONOTONIC,
    "monotonic_raw": getattr(time, "CLOCK_MONOTONIC_RAW", time.CLOCK_MONOTONIC),
    "realtime_coarse": time.CLOCK_REALTIME,
    "monotonic_coarse": time.CLOCK_MONOTONIC,
    "boottime": getattr(time, "CLOCK_BOOTTIME", time.CLOCK_MONOTONIC),
    "tai": getattr(time, "CLOCK_TAI", time.CLOCK_REALTIME),
}


class _MidWrite(Exception):
    """An attribute read as 0 bytes: a writer truncated it and has not written yet (every
    attribute shows at least a newline)."""


def kstrtobool(text: str) -> bool | None:
    """The kernel's kstrtobool: y/Y/t/T/1, n/N/f/F/0, on/off; None for anything else."""
    value = text.strip()
    if not value:
        return None
    if value[0] in "yYtT1":
        return True
    if value[0] in "nNfF0":
        return False
    if value[:2].lower() == "on":
        return True
    if value[:3].lower() == "off":
        return False
    return None


def _advance(due_ns: int, period_ns: int, now_ns: int) -> int:
    """The next due time of a periodic job; after a stall, skip what was missed."""
    due_ns += period_ns
    return due_ns if due_ns > now_ns else now_ns + period_ns


class FakeIioDevice:
    """One IIO device under ``root`` (its ``iio:deviceN`` directory) and its FIFO in
    ``dev_dir``, served by a daemon thread between :meth:`start` and :meth:`close`.

    ``template`` names the chip (:data:`~sims.iio.templates.TEMPLATES`).
    ``sampling_frequency`` [SPS] and ``gain_index`` (0..7, +-6.144 .. +-0.256 V) are the
    ads1015 power-on settings of every channel; ``vref_mv`` is the mcp3008's reference (the
    ads7950 family's is ``ADS7950_VREF_MV``, range 2: 0 .. 2 x VREF); ``trigger`` names an
    hrtimer trigger to provide as ``<root>/trigger<device_number>`` (the one configfs makes
    for a triggered-buffer driver);
    ``noise_lsb`` adds Gaussian conversion noise (RMS, in codes; ``seed`` seeds it).
    ``file_rate_hz`` is ignored (``_raw`` is converted when read); kept for compatibility.

    Each ``_raw`` FIFO has a server thread while the device is present; :meth:`remove` and
    :meth:`close` stop and join them (a reader blocked on a ``_raw`` then reads nothing).

    ``clock`` (CLOCK_MONOTONIC ns, e.g. a test's clock shared with the session under test)
    puts the buffer on a clock somebody else moves: :meth:`start` starts no thread for it,
    and :meth:`run_until` does on the caller's thread what falls due up to an instant, each
    scan converted and stamped at its own; the one-shot ``_raw`` reads stay on the real
    clock. Without it the buffer runs on CLOCK_MONOTONIC, served by the thread.
    """

    def __init__(self, root: str, dev_dir: str, pins: AnalogInputs, template: str = "ads1015",
                 device_number: int = 0, sampling_frequency: float = 128.0, seed: int = 0,
                 gain_index: int = 2, vref_mv: int = 3300, file_rate_hz: float = 100.0,
                 noise_lsb: float = 0.0, trigger: str = "",
                 clock: Callable[[], int] | None = None) -> None:
        self.chip = make_template(template, pins, sampling_frequency=sampling_frequency,
                                  gain_index=gain_index, vref_mv=vref_mv,
                                  noise_lsb=noise_lsb, seed=seed)
        self.root = root
        self.dev_dir = dev_dir
        self.pins = pins
        self.template = template
        self.device_number = device_number
        self.sampling_frequency = int(sampling_frequency)
        self.gain_index = gain_index
        self.vref_mv = int(vref_mv)
        self.file_rate_hz = file_rate_hz
        self.noise_lsb = noise_lsb
        self.trigger = trigger
        self.clock = clock or time.monotonic_ns
        self._manual = clock is not None      # run_until moves the buffer, not the thread
        self._trigger = HrtimerTrigger(trigger)
        self.errors: list[str] = []       # what the kernel would have refused, and why
        self.pushed_scans = 0
        self.dropped_scans = 0
        self.conversions = 0              # _raw reads answered with a code
        self.waits_ns: list[int] = []     # the conversion wait of each (ads1015: usleep_range)
        self.busy_reads = 0               # _raw reads during a capture (EBUSY on a kernel)
        self._lock = threading.Lock()           # the twin's state
        self._life = threading.Lock()           # start / remove / restore / close, one at a time
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._present = False
        self._dev: CharDevice | None = None
        self._raws = RawServers(self._answer, self._note, f"iio-{template}")
        self._power_on()

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def path(self) -> str:
        """The device directory, ``<root>/iio:deviceN``."""
        return os.path.join(self.root, f"iio:device{self.device_number}")

    @property
    def char_device(self) -> str:
        """The FIFO standing in for ``/dev/iio:deviceN``."""
        return os.path.join(self.dev_dir, f"iio:device{self.device_number}")

    @property
    def buffered(self) -> bool:
        return self.chip.buffered

    @property
    def trigger_path(self) -> str:
        """The hrtimer trigger's directory, ``<root>/trigger<N>`` with N the device number at
        :meth:`start` (a trigger keeps its number when the device is re-enumerated)."""
        return self._trigger.path or os.path.join(self.root, f"trigger{self.device_number}")

    @property
    def capturing(self) -> bool:
        with self._lock:
            return self._capture is not None

    @property
    def queued_scans(self) -> int:
        """Scans written to the FIFO and not read yet."""
        with self._lock:
            if self._capture is None or self._dev is None:
                return 0
            return self._dev.queued_bytes() // self._capture.encoder.scan_bytes

    def start(self) -> None:
        with self._life:
            with self._lock:
                self._build()
                if self.trigger:
                    # not part of the device: configfs made it, and it outlives a removal
                    self._trigger.create(os.path.join(self.root,
                                                      f"trigger{self.device_number}"))
            self._stop.clear()
            if self._manual:
                self._ran_ns = self.clock()
                return
            self._thread = threading.Thread(target=self._run, name=f"iio-{self.template}",
                                            daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._life:
            self._teardown()
            if self.trigger:
                HrtimerTrigger.remove(self.trigger_path)

    def __enter__(self) -> FakeIioDevice:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def remove(self) -> None:
        """The device goes away: its directory and FIFO disappear."""
        with self._life:
            self._teardown()

    def restore(self, device_number: int | None = None) -> None:
        """The device comes back (as ``iio:device<device_number>`` if given), freshly probed."""
        with self._life, self._lock:
            if self._present:
                raise ValueError(f"{self.path} is present: remove() it first")
            if device_number is not None:
                self.device_number = device_number
            self._power_on()
            self._build()

    # -- the tree --------------------------------------------------------------------------

    def _power_on(self) -> None:
        """Probe-time state of the kernel driver."""
        now = self.clock()
        self.chip.power_on(now)
        self._next_poll = now
        self._next_config = now
        self._capture: Capture | None = None
        self._clock = "realtime"
        self._enable_mtime: int | None = None
        self._shown: dict[str, str] = {}     # writable attributes as we last showed them

    def _files(self) -> dict[str, str]:
        """Every attribute file at probe time: relative path -> content."""
        files = {"name": f"{self.chip.name}\n", "current_timestamp_clock": "realtime\n"}
        if self.buffered:
            files["trigger/current_trigger"] = "\n"
            files.update({"buffer0/length": f"{KFIFO_DEFAULT_LENGTH}\n",
                          "buffer0/enable": "0\n", "buffer0/watermark": "1\n",
                          "buffer0/data_available": "0\n"})
        files.update(self.chip.files())
        if self.buffered:
            for ch in self.chip.channels:
                files[f"buffer0/in_{ch.name}_en"] = "0\n"
                files[f"buffer0/in_{ch.name}_index"] = f"{ch.scan_index}\n"
                files[f"buffer0/in_{ch.name}_type"] = f"{self.chip.scan_type(ch)}\n"
            files["buffer0/in_timestamp_en"] = "0\n"
            files["buffer0/in_timestamp_index"] = f"{self.chip.timestamp_index}\n"
            files["buffer0/in_timestamp_type"] = f"{TIMESTAMP_TYPE}\n"
        return files

    def _build(self) -> None:
        """Lay the tree out in a staging directory and rename it into place, so the device
        appears at once; make and hold the FIFO."""
        os.makedirs(self.root, exist_ok=True)
        os.makedirs(self.dev_dir, exist_ok=True)
        if os.path.lexists(self.path) or os.path.lexists(self.char_device):
            raise FileExistsError(f"{self.path} or {self.char_device} exists: another device "
                                  f"has number {self.device_number}")
        staging = tempfile.mkdtemp(prefix=".staging-", dir=self.root)
        files = self._files()
        try:
            for relative, content in files.items():
                target = os.path.join(staging, relative)
                os.makedirs(os.path.dirname(target), exist_ok=True)
                with open(target, "w", encoding="ascii") as handle:
                    handle.write(content)
            make_fifos(staging, self.chip.channels)
            if self.buffered:
                os.symlink("buffer0", os.path.join(staging, "buffer"))
                os.symlink("buffer0", os.path.join(staging, "scan_elements"))
            os.chmod(staging, 0o755)
            self._dev = CharDevice.create(self.char_device)
            os.rename(staging, self.path)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            if self._dev is not None:
                self._dev.remove()
                self._dev = None
            raise
        self._shown = {name: text for name, text in files.items()
                       if name.endswith(("_scale", "_sampling_frequency", "_clock"))}
        self._present = True
        self._raws.start(self.path, self.chip.channels)

    def _teardown(self) -> None:
        """Close our end of the FIFO (a reader then sees EOF), delete it and the tree; stop
        the ``_raw`` servers. Holds ``_life``, not ``_lock`` (the servers need ``_lock``)."""
        with self._lock:
            if not self._present:
                return
            self._present = False
            self._capture = None
            if self._dev is not None:
                self._dev.remove()
                self._dev = None
            servers = self._raws.stop()
            doomed = tempfile.mkdtemp(prefix=".removed-", dir=self.root)
            moved = os.path.join(doomed, "device")
            with contextlib.suppress(FileNotFoundError):
                os.rename(self.path, moved)          # from here on an open gets ENOENT
        with held_open(moved, self.chip.channels):
            self._raws.join(servers)
            shutil.rmtree(doomed, ignore_errors=True)

    def _attr(self, relative: str) -> str:
        return os.path.join(self.path, relative)

    def _read(self, relative: str) -> str:
        """An attribute's text (one open, read and close: polled hundreds of times a second)."""
        fd = os.open(self._attr(relative), os.O_RDONLY | os.O_CLOEXEC)
        try:
            return os.read(fd, 4096).decode("ascii", errors="replace")
        finally:
            os.close(fd)

    def _settled(self, relative: str) -> str:
        text = self._read(relative)
        if not text:
            raise _MidWrite(relative)
        return text

    def _replace(self, relative: str, text: str) -> None:
        """Rewrite an attribute atomically: readers see the old or the new text, never half."""
        target = self._attr(relative)
        temporary = os.path.join(os.path.dirname(target), f".{os.path.basename(target)}.tmp")
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        try:
            os.write(fd, text.encode("ascii"))
        finally:
            os.close(fd)
        os.replace(temporary, target)

    # -- one-shot reads: what a _raw server answers ----------------------------------------

    def _answer(self, channel: Channel, stop: threading.Event) -> bytes | None:
        """What a read of ``in_<channel>_raw`` returns now: the code and a newline; b"" for
        a read the kernel fails (EBUSY: a capture runs); None when stopped meanwhile."""
        chip = self.chip
        if not chip.direct_mode:
            # the driver converts at once (mcp320x: one SPI transfer; ti-ads7950 under its
            # own mutex, not claiming direct mode: a read during a capture works)
            with self._lock:
                if stop.is_set():
                    return None
                self.conversions += 1
                self.waits_ns.append(0)
                return f"{chip.convert(channel, time.monotonic_ns())}\n".encode("ascii")
        with chip.mutex:                                        # e.g. ads1015_data.lock
            with self._lock:
                if stop.is_set():
                    return None
                now = time.monotonic_ns()
                self._poll_enable(now)          # an enable written just before counts
                if self._capture is not None:   # iio_device_claim_direct_mode: -EBUSY
                    self.busy_reads += 1
                    self._note(f"in_{channel.name}_raw read during a buffered capture: "
                               "empty read (EBUSY on a kernel)")
                    return b""
                wait_ns = chip.begin_read(channel, now)
            try:
                deadline = now + wait_ns                        # usleep_range(conv_time, ...)
                while (left := deadline - time.monotonic_ns()) > 0:
                    if stop.wait(left / 1e9):
                        return None
                with self._lock:
                    if stop.is_set():
                        return None
                    chip.end_read()
                    self.conversions += 1
                    self.waits_ns.append(wait_ns)
                    return f"{chip.convert(channel, time.monotonic_ns())}\n".encode("ascii")
            finally:
                with self._lock:
                    if self._capture is None:
                        chip.idle(time.monotonic_ns())

    def _note(self, message: str) -> None:
        """Record a problem once (not again while it repeats)."""
        if not self.errors or self.errors[-1] != message:
            self.errors.append(message)

    # -- the thread ------------------------------------------------------------------------

    def run_until(self, until_ns: int) -> None:
        """With a ``clock`` of the caller's: do what falls due after the last call up to
        ``until_ns`` (scans, polls of ``enable`` and of the settings), each at its own
        instant, as the thread would have on time."""
        if not self._manual:
            raise RuntimeError("run_until needs the clock given to FakeIioDevice")
        now = max(self._ran_ns, self.clock())
        while True:
            with self._lock:
                due = self._tick(now)
            if due is None or due > until_ns:
                break
            now = max(due, now + 1)
        self._ran_ns = max(self._ran_ns, until_ns)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                with self._lock:
                    wake_ns = self._tick(time.monotonic_ns())
            except OSError as exc:
                self._note(f"twin tick failed: {exc}")
                wake_ns = time.monotonic_ns() + POLL_NS
            if wake_ns is None:
                self._stop.wait()       # nothing periodic (mcp3008): the servers do it all
            else:
                self._stop.wait(max(0, wake_ns - time.monotonic_ns()) / 1e9)

    def _tick(self, now: int) -> int | None:
        """Do what is due; return when something is due next [monotonic ns], None: never."""
        if not self.buffered:
            return None
        if not self._present:
            return now + POLL_NS
        if now >= self._next_config:
            self._poll_config()
            self._next_config = _advance(self._next_config, CONFIG_POLL_NS, now)
        if now >= self._next_poll or self._capture is not None:
            self._poll_enable(now)      # while capturing: before every scan written
            if self._batched():         # woken per watermark: enable at least every 20 ms
                self._next_poll = now + BATCHED_POLL_NS
            elif now >= self._next_poll:
                self._next_poll = _advance(self._next_poll, POLL_NS, now)
        wake = [self._next_poll, self._next_config]
        if self._capture is not None:
            self._emit_due(now)
            wake.append(self._next_scan_wake())
        return min(wake)

    def _batched(self) -> bool:
        """Whether the capture is woken once per watermark rather than per scan."""
        capture = self._capture
        return (capture is not None and capture.watermark > 1
                and self.chip.converts_when_due)

    def _next_scan_wake(self) -> int:
        """When the capture needs the thread next: at the next scan (a chip that converts
        live inputs when its timer fires), or, for a chip on an absolute schedule, at the
        scan that brings the kfifo up to the watermark (the scans before it are converted
        then, each at its own instant)."""
        capture = self._capture
        assert capture is not None and self._dev is not None
        if not self._batched():
            return capture.next_ns
        queued = self._dev.queued_bytes() // capture.encoder.scan_bytes
        need = max(1, capture.watermark - queued - len(capture.held))
        return capture.due_ns(capture.k + need - 1)

    # -- settings --------------------------------------------------------------------------

    def _poll_config(self) -> None:
        """Pick up written scales, rates and the timestamp clock; undo invalid writes."""
        for relative, apply in self.chip.writable():
            self._take(relative, apply)
        self._take("current_timestamp_clock", self._set_clock)
        if self.trigger and self._trigger.path:
            self._poll_trigger_rate()
        queued = 0
        if self._capture is not None and self._dev is not None:
            queued = self._dev.queued_bytes() // self._capture.encoder.scan_bytes
        if self._shown.get("buffer0/data_available") != f"{queued}\n":
            self._replace("buffer0/data_available", f"{queued}\n")
            self._shown["buffer0/data_available"] = f"{queued}\n"

    def _take(self, relative: str, apply: Callable[[str], str | None]) -> None:
        """If ``relative`` was written, ``apply(text)`` -> the text to show, or None when the
        kernel would have refused the write (we then show the previous value)."""
        try:
            text = self._read(relative)
        except FileNotFoundError:
            return
        if not text.strip() or text == self._shown.get(relative):
            return    # unchanged, or caught between a writer's truncate and its write
        shown = apply(text)
        refused = shown is None
        if shown is None:
            shown = self._shown.get(relative, "")
        self._replace(relative, shown)
        self._shown[relative] = shown
        if refused:     # noted once the file shows the value kept: who sees it sees that
            self.errors.append(f"{relative}: {text.strip()!r} refused (EINVAL on a kernel)")

    def _set_clock(self, text: str) -> str | None:
        if text.strip() not in CLOCKS:
            return None
        self._clock = text.strip()
        return f"{self._clock}\n"

    def _poll_trigger_rate(self) -> None:
        """A written trigger sampling_frequency applies at once, as hrtimer's does (to a
        running capture from its next expiry); a refused one is written back."""
        rate, refused = self._trigger.poll()
        if refused is not None:
            self.errors.append(refused)
        elif rate is not None and self._capture is not None and self.chip.trigger_paced:
            self._capture.rate_sps = rate

    # -- the buffer ------------------------------------------------------------------------

    def _poll_enable(self, now: int) -> None:
        relative = "buffer0/enable"
        try:
            mtime = os.stat(self._attr(relative)).st_mtime_ns   # before the read: see _start
            state = kstrtobool(self._read(relative))
        except FileNotFoundError:
            return
        if state is None:
            return    # empty (mid-write) or garbage: the kernel would have refused it
        rewritten = mtime != self._enable_mtime
        self._enable_mtime = mtime
        if state and (self._capture is None or rewritten):
            with contextlib.suppress(_MidWrite):    # a setting is being written: the capture
                self._start_capture(now)            # stays off, the next poll tries again
        elif not state and self._capture is not None:
            self._capture = None
            self.chip.capture_stopped(now)
            self._drain()       # nothing of this run may be read as the next run's data

    def _refusal(self, enabled: list[Channel], trigger: str, rate: float) -> str | None:
        """Why the kernel would refuse to enable the buffer; None: it would not."""
        paced = self.chip.trigger_paced
        if not enabled:
            return ("no voltage scan element enabled (kernel: 'At least one scan element "
                    "must be enabled first')")
        if paced and trigger and trigger != self.trigger:
            return (f"no trigger named {trigger!r} (kernel: EINVAL on the current_trigger "
                    f"write; the trigger here is {self.trigger!r})")
        if paced and trigger and not rate > 0:
            return "the trigger's sampling_frequency is not a positive number"
        if len(enabled) > 1 and self.chip.onehot:
            return (f"{' and '.join(ch.name for ch in enabled)} enabled: {self.chip.driver} "
                    "buffers one channel at a time (iio_validate_scan_mask_onehot: the kernel "
                    "refuses the second _en write)")
        if not trigger:
            return ("no trigger in trigger/current_trigger (kernel: 'Buffer not started: "
                    "no trigger')")
        return None

    def _start_capture(self, now: int) -> None:
        chip = self.chip
        if self._capture is not None:
            self._capture = None
            chip.capture_stopped(now)
        self._poll_config()     # rate, scale and clock written before enable apply to this run
        enabled = [ch for ch in chip.channels
                   if kstrtobool(self._settled(f"buffer0/in_{ch.name}_en"))]
        timestamp = bool(kstrtobool(self._settled("buffer0/in_timestamp_en")))
        trigger = self._settled("trigger/current_trigger").strip()
        length_text = self._settled("buffer0/length")
        rate = 0.0
        if chip.trigger_paced and trigger and trigger == self.trigger:
            rate = self._trigger.rate() or 0.0
        reason = self._refusal(enabled, trigger, rate)
        if reason is not None:
            self._replace("buffer0/enable", "0\n")
            self._enable_mtime = os.stat(self._attr("buffer0/enable")).st_mtime_ns
            self.errors.append(f"buffer enable refused: {reason}")   # once enable shows 0
            return
        try:
            length = max(1, int(length_text.strip()))
        except ValueError:
            length = KFIFO_DEFAULT_LENGTH
        watermark = self._watermark(length)
        capacity = kfifo_capacity(length)
        # the enabled channels in index order, the timestamp last (8-aligned)
        elements = [(ch.name, ch.scan_index, chip.scan_type(ch)) for ch in enabled]
        if timestamp:
            elements.append(("timestamp", chip.timestamp_index, TIMESTAMP_TYPE))
        encoder = ScanLayout(elements).encoder({ch.name: chip.fill(ch) for ch in enabled})
        assert self._dev is not None
        self._dev.size_pipe(capacity * encoder.scan_bytes)
        self._drain()
        if not chip.trigger_paced:
            rate = chip.capture_rate(enabled[0])
        chip.capture_started(tuple(enabled))
        self._capture = Capture(tuple(enabled), encoder, timestamp, CLOCKS[self._clock], rate,
                                now, capacity, next_ns=now + round(1e9 / rate),
                                watermark=watermark)

    def _watermark(self, length: int) -> int:
        """``buffer0/watermark`` as the kernel holds it at enable: 1 to ``length`` scans
        (iio_buffer_store_watermark refuses 0 and more than the length with EINVAL; a length
        written below it lowers it). What the kernel would have refused is undone."""
        text = self._settled("buffer0/watermark").strip()
        try:
            watermark = int(text)
        except ValueError:
            watermark = 0
        refused = watermark < 1
        watermark = min(max(watermark, 1), length)
        if text != str(watermark):
            self._replace("buffer0/watermark", f"{watermark}\n")
        if refused:     # noted once the file shows the value kept
            self.errors.append(f"buffer0/watermark: {text!r} refused (EINVAL on a kernel)")
        return watermark

    def _emit_due(self, now: int) -> None:
        """Write every scan due by ``now``, each converted and stamped at its own instant."""
        capture = self._capture
        assert capture is not None and self._dev is not None
        offset = 0
        if capture.clock_id != time.CLOCK_MONOTONIC:
            offset = time.clock_gettime_ns(capture.clock_id) - time.monotonic_ns()
        limit = capture.capacity_scans * capture.encoder.scan_bytes
        capture.held.extend(self.chip.due_scans(capture, now, offset, self._manual))
        if not capture.held:
            return
        queued = self._dev.queued_bytes() // capture.encoder.scan_bytes
        if queued + len(capture.held) < capture.watermark:
            return                  # a poll()ing reader would not wake yet: hold them
        held, capture.held = capture.held, []
        pushed = self._dev.push_many(held, limit)
        self.pushed_scans += pushed
        self.dropped_scans += len(held) - pushed

    def _drain(self) -> None:
        assert self._dev is not None
        self._dev.drain()
