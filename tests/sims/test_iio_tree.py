"""The fake IIO tree on its own: the files the kernel drivers make, values converted when
``_raw`` is read (with the kernel drivers' waits), the packed scans on the FIFO read with
plain os calls, refusals, removal. Driver code only where the time its one-shot read takes is
measured."""

import errno
import os
import select
import stat
import struct
import sys
import threading
import time

import pytest

from drivers.adc.iio import IioAdc
from sims.analog import AnalogInputs
from sims.iio_tree import (
    ADS7950_CONVERT_MAX_NS,
    ADS7950_STAMP_LAG_NS,
    FakeIioDevice,
    ads1015_conv_time_us,
    format_fractional_log2,
    kstrtobool,
)
from tests.conftest import SharedClock, wait_for

ENDIAN = "le" if sys.byteorder == "little" else "be"


class Level:
    """A voltage source a test can turn."""

    def __init__(self, volts: float) -> None:
        self.volts = volts

    def __call__(self, mono_ns: int) -> float:
        return self.volts


@pytest.fixture
def level():
    return Level(1.0)


@pytest.fixture
def pins(level):
    inputs = AnalogInputs(seed=5)
    inputs.connect(0, level)
    inputs.connect(1, lambda mono_ns: 0.25)
    inputs.connect(3, lambda mono_ns: 0.5)
    return inputs


@pytest.fixture
def make(tmp_path, pins):
    devices = []

    def build(**kwargs):
        fake = FakeIioDevice(str(tmp_path / "iio"), str(tmp_path / "dev"), pins, **kwargs)
        fake.start()
        devices.append(fake)
        return fake

    yield build
    for fake in devices:
        fake.close()


class Recorder:
    """A source that remembers when it was sampled."""

    def __init__(self, volts: float) -> None:
        self.volts = volts
        self.sampled: list[int] = []

    def __call__(self, mono_ns: int) -> float:
        self.sampled.append(mono_ns)
        return self.volts


def _read(fake, relative):
    with open(os.path.join(fake.path, relative)) as handle:
        return handle.read()


def _raw(fake, channel):
    """Read ``in_<channel>_raw`` as drivers.adc.iio does: open, one read, close."""
    fd = os.open(os.path.join(fake.path, f"in_{channel}_raw"), os.O_RDONLY | os.O_CLOEXEC)
    try:
        return os.read(fd, 4096).decode("ascii")
    finally:
        os.close(fd)


@pytest.fixture
def open_adc():
    opened = []

    def make(fake):
        adc = IioAdc(fake.template, iio_root=fake.root, dev_dir=fake.dev_dir)
        adc.open()
        opened.append(adc)
        return adc

    yield make
    for adc in opened:
        adc.close()


def _timed_read(adc, channel):
    """(code, elapsed ns) of one one-shot read through the driver."""
    start = time.monotonic_ns()
    sample = adc.read(channel)
    return sample.raw, time.monotonic_ns() - start


def _write(fake, relative, text):
    with open(os.path.join(fake.path, relative), "w") as handle:
        handle.write(text)


def test_ads1015_tree_is_laid_out_as_ti_ads1015_does(make):
    fake = make()
    assert fake.path.endswith("iio:device0")
    assert _read(fake, "name") == "ads1015\n"
    channels = ["voltage0-voltage1", "voltage0-voltage3", "voltage1-voltage3",
                "voltage2-voltage3", "voltage0", "voltage1", "voltage2", "voltage3"]
    for index, channel in enumerate(channels):
        assert _read(fake, f"in_{channel}_scale") == "0.062500000\n"
        assert _read(fake, f"in_{channel}_sampling_frequency") == "128\n"
        assert _read(fake, f"buffer0/in_{channel}_index") == f"{index}\n"
        assert _read(fake, f"scan_elements/in_{channel}_type") == f"{ENDIAN}:s16/16>>0\n"
        assert _read(fake, f"scan_elements/in_{channel}_en") == "0\n"
    assert _read(fake, "buffer0/in_timestamp_index") == "8\n"
    assert _read(fake, "buffer0/in_timestamp_type") == f"{ENDIAN}:s64/64>>0\n"
    assert _read(fake, "scale_available") == "0.1875 0.125 0.0625 0.03125 0.015625 0.007813\n"
    assert _read(fake, "sampling_frequency_available") == "8 16 32 64 128 250 475 860\n"
    assert _read(fake, "current_timestamp_clock") == "realtime\n"
    assert _read(fake, "trigger/current_trigger") == "\n"
    assert [_read(fake, f"buffer0/{a}") for a in ("length", "enable", "watermark",
                                                  "data_available")] == ["2\n", "0\n", "1\n",
                                                                         "0\n"]
    assert os.readlink(os.path.join(fake.path, "buffer")) == "buffer0"
    assert os.readlink(os.path.join(fake.path, "scan_elements")) == "buffer0"
    assert _read(fake, "in_voltage0_raw") == "16000\n"
    assert _read(fake, "in_voltage0-voltage1_raw") == "12000\n"
    raw = os.path.join(fake.path, "in_voltage0_raw")
    assert stat.S_ISFIFO(os.stat(raw).st_mode) and not os.path.isfile(raw)   # a deviation
    assert not [n for n in os.listdir(os.path.dirname(fake.path)) if n.startswith(".")]
    assert not [n for n in os.listdir(fake.path) if n.startswith(".")]
    assert os.path.exists(fake.char_device)


@pytest.mark.parametrize("gain_index, scale, code", [
    (0, "0.187500000", 5333), (1, "0.125000000", 8000), (5, "0.007812500", 32767),
])
def test_gain_sets_scale_and_codes(make, gain_index, scale, code):
    fake = make(gain_index=gain_index)
    assert _read(fake, "in_voltage0_scale") == f"{scale}\n"
    assert _read(fake, "in_voltage0_raw") == f"{code}\n"


def test_mcp3008_tree_is_laid_out_as_mcp320x_does(make):
    fake = make(template="mcp3008", vref_mv=5000)
    names = os.listdir(fake.path)
    raws = sorted(n for n in names if n.endswith("_raw"))
    assert len(raws) == 16
    for a, b in ((0, 1), (1, 0), (2, 3), (3, 2), (4, 5), (5, 4), (6, 7), (7, 6)):
        assert f"in_voltage{a}-voltage{b}_raw" in raws
    assert _read(fake, "name") == "mcp3008\n"
    assert _read(fake, "in_voltage_scale") == "4.882812500\n"
    assert _read(fake, "in_voltage-voltage_scale") == "4.882812500\n"
    assert not {"buffer0", "trigger", "scan_elements", "sampling_frequency"} & set(names)
    assert _read(fake, "in_voltage0_raw") == f"{round(1.0 / 5.0 * 1024)}\n"
    assert _read(fake, "in_voltage1-voltage0_raw") == "0\n"       # no negative codes


def test_kernel_formatting_and_booleans():
    assert format_fractional_log2(2048, 15) == "0.062500000"
    assert format_fractional_log2(3300, 10) == "3.222656250"
    assert format_fractional_log2(256, 15) == "0.007812500"
    assert [kstrtobool(t) for t in ("1\n", "0", "y", "N", "on", "off", "", "2")] == [
        True, False, True, False, True, False, None, None]


@pytest.mark.parametrize("template", ["ads1015", "mcp3008"])
def test_raw_reads_convert_when_read_and_are_never_torn(make, level, template):
    fake = make(template=template, sampling_frequency=860, vref_mv=2048)
    lsb_v = 0.0000625 if template == "ads1015" else 0.002
    for reads in range(2000):
        level.volts = lsb_v * (reads % 500)
        # one read as the driver does, or read to EOF; fresh: never a period old
        text = _raw(fake, "voltage0") if reads % 2 else _read(fake, "in_voltage0_raw")
        assert text == f"{reads % 500}\n"
    assert fake.conversions == 2000 and fake.errors == []


@pytest.mark.parametrize("template", ["ads1015", "mcp3008"])
def test_a_step_is_seen_by_the_first_read_after_it(make, pins, template):
    fake = make(template=template, sampling_frequency=860)
    step_ns = time.monotonic_ns() + 30_000_000
    pins.connect(0, lambda mono_ns: 1.0 if mono_ns >= step_ns else 0.0)
    assert _raw(fake, "voltage0") == "0\n"
    wait_for(lambda: time.monotonic_ns() >= step_ns, 2, "the step")
    assert int(_raw(fake, "voltage0")) > 0


def test_ads1015_channel_change_waits_two_conversions_plus_10_percent(make, pins, open_adc):
    fake = make(sampling_frequency=860)
    recorder = Recorder(1.0)
    pins.connect(0, recorder)
    adc = open_adc(fake)
    conv_ns = ads1015_conv_time_us(860, 860) * 1000         # 2558 us
    first_ns = ads1015_conv_time_us(128, 860) * 1000        # from the reset value's 128 SPS
    code, elapsed = _timed_read(adc, "voltage1")
    assert code == 4000 and elapsed >= first_ns
    assert fake.waits_ns == [first_ns]
    changes = []
    for _ in range(10):
        start = time.monotonic_ns()
        code, elapsed = _timed_read(adc, "voltage0")
        assert code == 16000
        assert recorder.sampled[-1] >= start + conv_ns      # converted at the end of the wait
        changes.append(elapsed)
        changes.append(_timed_read(adc, "voltage1")[1])
    assert min(changes) >= conv_ns
    assert fake.waits_ns[1:] == [conv_ns] * 20              # each change: the full wait
    for _ in range(20):
        start = time.monotonic_ns()
        code, elapsed = _timed_read(adc, "voltage0")
        end = time.monotonic_ns()
        assert code == 16000 and start <= recorder.sampled[-1] <= end
    assert fake.waits_ns[21:] == [conv_ns] + [0] * 19       # then the latest conversion, at once


def test_ads1015_scale_change_on_the_same_channel_reprograms_too(make, open_adc):
    fake = make(sampling_frequency=860)
    adc = open_adc(fake)
    adc.read("voltage0")
    _write(fake, "in_voltage0_scale", "0.125\n")
    wait_for(lambda: _read(fake, "in_voltage0_scale") == "0.125000000\n", 2, "the scale")
    start = time.monotonic_ns()
    assert _raw(fake, "voltage0") == "8000\n"
    assert time.monotonic_ns() - start >= ads1015_conv_time_us(860, 860) * 1000


def test_ads1015_wakes_from_autosuspend_with_a_full_wait(make, open_adc, monkeypatch):
    monkeypatch.setattr("sims.iio.ads1015.ADS1015_SLEEP_DELAY_NS", 100_000_000)
    fake = make(sampling_frequency=860)
    adc = open_adc(fake)
    adc.read("voltage0")
    conv_ns = ads1015_conv_time_us(860, 860) * 1000
    for _ in range(5):
        adc.read("voltage0")
    assert fake.waits_ns[1:] == [0] * 5                     # awake: the latest conversion
    idle_from = time.monotonic_ns()
    wait_for(lambda: time.monotonic_ns() > idle_from + 150_000_000, 2, "the autosuspend")
    assert _timed_read(adc, "voltage0")[1] >= conv_ns       # resumed: conv_invalid
    assert fake.waits_ns[-1] == conv_ns


def test_ads1015_readers_of_two_channels_wait_for_each_other(make):
    fake = make(sampling_frequency=860)
    _raw(fake, "voltage2")                                  # the MUX is on neither
    results = {}
    go = threading.Barrier(3)

    def reader(channel):
        go.wait()
        results[channel] = _raw(fake, channel)

    threads = [threading.Thread(target=reader, args=(ch,)) for ch in ("voltage0", "voltage1")]
    for thread in threads:
        thread.start()
    go.wait()
    start = time.monotonic_ns()
    for thread in threads:
        thread.join(5)
    elapsed = time.monotonic_ns() - start
    assert results == {"voltage0": "16000\n", "voltage1": "4000\n"}
    assert elapsed >= 2 * ads1015_conv_time_us(860, 860) * 1000   # one MUX: one after the other


def test_mcp3008_converts_at_the_read_without_waiting(make, pins, open_adc):
    fake = make(template="mcp3008", vref_mv=5000)
    recorder = Recorder(1.0)
    pins.connect(0, recorder)
    adc = open_adc(fake)
    for channel in ("voltage0", "voltage1") * 10:
        start = time.monotonic_ns()
        code, _ = _timed_read(adc, channel)
        end = time.monotonic_ns()
        assert code == (205 if channel == "voltage0" else 51)
        if channel == "voltage0":
            assert start <= recorder.sampled[-1] <= end   # sampled during the read
    assert fake.waits_ns == [0] * 20                        # an SPI transfer, not a 1/DR wait


def test_reader_that_closes_without_reading_does_not_disturb_the_next(make):
    fake = make(sampling_frequency=860)
    for _ in range(20):
        os.close(os.open(os.path.join(fake.path, "in_voltage0_raw"), os.O_RDONLY))
        assert _raw(fake, "voltage0") == "16000\n"
    assert fake.errors == []


def test_written_scale_and_rate_are_honoured_or_refused(make):
    fake = make()
    _write(fake, "in_voltage0_scale", "0.125")
    wait_for(lambda: _read(fake, "in_voltage0_scale") == "0.125000000\n", 2, "the scale")
    wait_for(lambda: _read(fake, "in_voltage0_raw") == "8000\n", 2, "the code at +-4.096 V")
    _write(fake, "in_voltage0_scale", "0.5\n")
    wait_for(lambda: fake.errors, 2, "the refusal")
    assert _read(fake, "in_voltage0_scale") == "0.125000000\n"
    assert "in_voltage0_scale: '0.5' refused" in fake.errors[0]
    _write(fake, "in_voltage1_sampling_frequency", "100\n")
    wait_for(lambda: len(fake.errors) == 2, 2, "the second refusal")
    assert _read(fake, "in_voltage1_sampling_frequency") == "128\n"


def _enable(fake, channels, timestamp=True, clock=None, trigger="hrtimer0", length=None):
    if clock:
        _write(fake, "current_timestamp_clock", f"{clock}\n")
    _write(fake, "trigger/current_trigger", f"{trigger}\n")
    for channel in channels:
        _write(fake, f"scan_elements/in_{channel}_en", "1\n")
    _write(fake, "scan_elements/in_timestamp_en", "1\n" if timestamp else "0\n")
    if length:
        _write(fake, "buffer0/length", f"{length}\n")
    _write(fake, "buffer0/enable", "1\n")


@pytest.fixture
def fifo(make):
    fds = []

    def open_fifo(fake):
        fd = os.open(fake.char_device, os.O_RDONLY | os.O_NONBLOCK)
        fds.append(fd)
        return fd

    yield open_fifo
    for fd in fds:
        os.close(fd)


def _read_bytes(fd, count, timeout_s=3.0):
    data = b""
    deadline = time.monotonic() + timeout_s
    while len(data) < count:
        if time.monotonic() > deadline:
            pytest.fail(f"only {len(data)} of {count} bytes")
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            data += os.read(fd, count - len(data))
    return data


def test_fifo_carries_s16_pad_s64_scans(make, fifo):
    fake = make()
    fd = fifo(fake)
    _enable(fake, ["voltage0"], clock="monotonic")
    data = _read_bytes(fd, 4 * 16)
    scans = [data[i:i + 16] for i in range(0, len(data), 16)]
    stamps = []
    for scan in scans:
        code, stamp = struct.unpack("=h6xq", scan)
        assert code == 16000 and scan[2:8] == bytes(6)
        stamps.append(stamp)
    assert [b - a for a, b in zip(stamps, stamps[1:], strict=False)] == [7812500] * 3
    assert 0 < time.monotonic_ns() - stamps[-1] < 1e9
    assert fake.errors == []


def test_fifo_without_timestamp_carries_2_byte_scans_stamped_realtime_by_default(make, fifo):
    fake = make(sampling_frequency=860)
    fd = fifo(fake)
    _enable(fake, ["voltage0-voltage1"], timestamp=False)
    data = _read_bytes(fd, 10)
    assert struct.unpack("=5h", data) == (12000,) * 5
    _write(fake, "buffer0/enable", "0\n")
    wait_for(lambda: not fake.capturing, 2, "the stop")
    _write(fake, "scan_elements/in_timestamp_en", "1\n")
    _write(fake, "buffer0/enable", "1\n")
    _, stamp = struct.unpack("=h6xq", _read_bytes(fd, 16))
    assert abs(time.time_ns() - stamp) < 1e9       # CLOCK_REALTIME: IIO's default


@pytest.mark.parametrize("channels, trigger, reason", [
    (["voltage0", "voltage1"], "hrtimer0", "one channel at a time"),
    ([], "hrtimer0", "At least one scan element"),
    (["voltage2"], "", "no trigger"),
])
def test_enable_is_refused_as_the_kernel_refuses_it(make, channels, trigger, reason):
    fake = make()
    _enable(fake, channels, trigger=trigger)
    wait_for(lambda: fake.errors, 2, "the refusal")
    assert reason in fake.errors[0]
    assert _read(fake, "buffer0/enable") == "0\n"
    assert not fake.capturing


def test_raw_read_during_a_capture_is_empty_as_the_kernel_refuses_it(make, fifo):
    fake = make(sampling_frequency=860)
    fd = fifo(fake)
    assert _raw(fake, "voltage3") == "8000\n"
    _enable(fake, ["voltage0"])
    assert _raw(fake, "voltage3") == ""            # right after enable: EBUSY on a kernel
    assert fake.capturing and fake.busy_reads == 1
    assert "empty read (EBUSY on a kernel)" in fake.errors[-1]
    assert struct.unpack("=h6xq", _read_bytes(fd, 16))[0] == 16000
    _write(fake, "buffer0/enable", "0\n")
    start = time.monotonic_ns()
    assert _raw(fake, "voltage0") == "16000\n"    # right after disable: converts again,
    assert time.monotonic_ns() - start < ads1015_conv_time_us(860, 860) * 1000 / 2  # MUX kept
    assert not fake.capturing


def test_kfifo_holds_a_power_of_two_scans_and_drops_the_rest(make, fifo):
    fake = make(sampling_frequency=860)
    fd = fifo(fake)
    _enable(fake, ["voltage3"], length=10)            # kfifo rounds up to 16
    wait_for(lambda: fake.dropped_scans > 5, 3, "drops")
    assert fake.queued_scans == 16
    wait_for(lambda: _read(fake, "buffer0/data_available") == "16\n", 2, "data_available")
    data = os.read(fd, 4096)
    assert len(data) == 16 * 16
    assert struct.unpack("=h6xq", data[:16])[0] == 8000


def test_remove_and_restore(make, fifo):
    fake = make()
    fd = fifo(fake)
    _write(fake, "in_voltage0_scale", "0.125\n")
    wait_for(lambda: _read(fake, "in_voltage0_raw") == "8000\n", 2, "the new gain")
    _enable(fake, ["voltage0"])
    _read_bytes(fd, 16)
    fake.remove()
    assert not os.path.exists(fake.path) and not os.path.exists(fake.char_device)
    while os.read(fd, 4096):                           # what was queued, then EOF
        pass
    with pytest.raises(FileNotFoundError):
        _raw(fake, "voltage0")
    fake.restore()
    with pytest.raises(ValueError, match="remove"):
        fake.restore()
    fake.remove()
    fake.restore(device_number=5)
    assert fake.path.endswith("iio:device5") and os.path.exists(fake.char_device)
    assert _read(fake, "in_voltage0_scale") == "0.062500000\n"      # power-on settings
    assert _read(fake, "in_voltage0_raw") == "16000\n"
    assert _read(fake, "buffer0/enable") == "0\n"


def _start_blocked_readers(fake):
    """Readers caught in every state a _raw read can be in at 8 SPS (a 146 ms wait): one in
    its conversion, one whose server waits for the chip, one waiting in open for a server."""
    def inode(channel):
        return os.stat(os.path.join(fake.path, f"in_{channel}_raw")).st_ino

    outcomes = {}

    def reader(name, channel):
        try:
            outcomes[name] = _raw(fake, channel)
        except OSError as exc:
            outcomes[name] = errno.errorcode[exc.errno]

    threads = []
    for name, channel in (("converting", "voltage0"), ("waiting for the chip", "voltage1"),
                          ("in open", "voltage0")):
        before = inode(channel)
        thread = threading.Thread(target=reader, args=(name, channel))
        thread.start()
        threads.append(thread)
        if name != "in open":       # accepted: its server renewed the FIFO
            wait_for(lambda ch=channel, ino=before: inode(ch) != ino, 2, f"reader {name}")
    return threads, outcomes


def _iio_threads():
    return [t.name for t in threading.enumerate() if t.name.startswith("iio-") and t.is_alive()]


def test_remove_restore_and_close_release_blocked_readers(make):
    fake = make(sampling_frequency=8)
    threads, outcomes = _start_blocked_readers(fake)
    fake.remove()
    assert not any("did not stop" in e for e in fake.errors)      # none waited out
    for thread in threads:
        thread.join(2)
        assert not thread.is_alive()
    assert set(outcomes.values()) <= {"", "ENOENT"}, outcomes     # nothing, or gone
    assert not fake.conversions
    assert _iio_threads() == ["iio-ads1015"]                      # servers gone, tick left
    fake.restore()
    assert _raw(fake, "voltage3") == "8000\n"
    threads, outcomes = _start_blocked_readers(fake)
    fake.close()
    assert not any("did not stop" in e for e in fake.errors)
    for thread in threads:
        thread.join(2)
        assert not thread.is_alive()
    assert set(outcomes.values()) <= {"", "ENOENT"}, outcomes
    assert _iio_threads() == []
    assert not os.path.exists(fake.path)


def test_close_stops_every_server_and_leaves_no_threads(make):
    for template in ("ads1015", "mcp3008"):
        fake = make(template=template)
        assert len(_iio_threads()) == 1 + (8 if template == "ads1015" else 16)
        _raw(fake, "voltage0")
        fake.close()
        assert not any("did not stop" in e for e in fake.errors)    # none waited out
        assert _iio_threads() == []


def test_constructor_checks():
    pins = AnalogInputs()
    with pytest.raises(ValueError, match="unknown IIO template"):
        FakeIioDevice("r", "d", pins, template="ad7091")
    with pytest.raises(ValueError, match="8, 16, 32"):
        FakeIioDevice("r", "d", pins, sampling_frequency=100)


def _arm_capture(fake, channels):
    """A triggered capture of ``channels`` and the timestamp at 500 scans/s from trigger t0,
    stamped on CLOCK_MONOTONIC, into a 64-scan buffer (not yet enabled)."""
    with open(os.path.join(fake.root, "trigger0", "sampling_frequency"), "w") as f:
        f.write("500\n")
    for name in (*channels, "timestamp"):
        _write(fake, f"buffer0/in_{name}_en", "1\n")
    _write(fake, "trigger/current_trigger", "t0\n")
    _write(fake, "current_timestamp_clock", "monotonic\n")
    _write(fake, "buffer0/length", "64\n")


@pytest.mark.parametrize(("template", "bits"), [("ads7950", 12), ("ads7954", 10),
                                                ("ads7958", 8)])
def test_ads7950_family_tree_scans_and_trigger(make, template, bits):
    clock = SharedClock()
    fake = make(template=template, trigger="t0", clock=clock)
    clock.twins.append(fake)
    shift = 12 - bits
    assert _read(fake, "name") == f"{template}\n"
    assert _read(fake, "in_voltage_scale") == f"{format_fraction(5000, 2**bits - 1)}\n"
    assert _read(fake, "buffer0/in_voltage2_type") == f"{ENDIAN}:u{bits}/16>>{shift}\n"
    assert _read(fake, "buffer0/in_timestamp_index") == "4\n"
    assert not os.path.exists(os.path.join(fake.path, "in_voltage0_sampling_frequency"))
    # one-shot: the code; 1.0 V on input 0, 0.25 V on input 1, 1 LSB = 5 V / 2**bits
    assert int(_raw(fake, "voltage0")) == round(1.0 / (5.0 / 2**bits))
    trigger = os.path.join(fake.root, "trigger0")
    with open(os.path.join(trigger, "name")) as f:
        assert f.read() == "t0\n"
    _arm_capture(fake, ("voltage0", "voltage1"))
    fd = os.open(fake.char_device, os.O_RDONLY | os.O_NONBLOCK)
    try:
        _write(fake, "buffer0/enable", "1\n")
        enabled_ns = clock()
        clock.sleep(0.041)              # seen at once; a scan every 2 ms from 2 ms on
        assert fake.queued_scans == 20
        data = os.read(fd, 16 * 20)
    finally:
        os.close(fd)
    scans = list(struct.iter_unpack("=2H4xq", data))
    for word0, word1, _ in scans:
        # the channel address above the code, left-justified in 12 bits
        assert word0 >> 12 == 0 and word1 >> 12 == 1
        assert (word0 & 0xFFF) >> shift == round(1.0 / (5.0 / 2**bits))
        assert (word1 & 0xFFF) >> shift == round(0.25 / (5.0 / 2**bits))
    # 500 scans/s, each stamped as the kernel does: after its transfer
    assert [stamp for _, _, stamp in scans] == [
        enabled_ns + 2_000_000 * k + ADS7950_STAMP_LAG_NS for k in range(1, 21)]


def test_ads7950_stamps_a_scan_after_the_inputs_it_converted(make, pins):
    """The twin's conversions are Python: one held up (its thread preempted) between the
    hrtimer's instant and the inputs it reads is converted again, so that no stamp precedes
    what it stamps (a session sorts scans into emitter-on and -off windows by their stamps)
    nor follows it by more than the chip's lag and the longest conversion kept."""
    read_ns = []

    def held_once(mono_ns):
        if len(read_ns) == 10:
            time.sleep(0.003)           # the 11th scan's conversion preempted for 3 ms
        read_ns.append(time.monotonic_ns())
        return 1.0

    pins.connect(0, held_once)
    fake = make(template="ads7950", trigger="t0")
    _arm_capture(fake, ("voltage0",))
    fd = os.open(fake.char_device, os.O_RDONLY | os.O_NONBLOCK)
    try:
        _write(fake, "buffer0/enable", "1\n")
        wait_for(lambda: fake.queued_scans >= 20, 5, "scans")
        data = os.read(fd, 16 * 20)
    finally:
        os.close(fd)
    stamps = [stamp for _, stamp in struct.iter_unpack("=H6xq", data)]
    assert len(read_ns) > len(stamps)          # the held conversion done again
    longest = ADS7950_CONVERT_MAX_NS + ADS7950_STAMP_LAG_NS
    for stamp in stamps:
        assert any(stamp - longest <= t <= stamp for t in read_ns), stamp


def format_fraction(numerator, denominator):
    nano = numerator * 1_000_000_000 // denominator
    return f"{nano // 1_000_000_000}.{nano % 1_000_000_000:09d}"


def test_hrtimer_rate_is_parsed_as_the_kernel_parses_it(make):
    from sims.iio_tree import parse_hrtimer_rate

    assert parse_hrtimer_rate("1000\n") == 1000.0
    assert parse_hrtimer_rate("2.5") == 2.5
    assert parse_hrtimer_rate("12.34567") == 12.345        # milli-hertz
    for refused in ("1e3", "-5", "0", "fast", ""):
        assert parse_hrtimer_rate(refused) is None
    fake = make(template="ads7950", trigger="t0")
    path = os.path.join(fake.root, "trigger0", "sampling_frequency")
    with open(path, "w") as f:
        f.write("1e+06\n")
    def written_back():
        with open(path) as f:
            return f.read() == "100\n"

    wait_for(written_back, 2, "the refused rate written back")
    assert any("refused" in e for e in fake.errors)


def test_ads7950_refuses_a_trigger_it_does_not_have(make):
    fake = make(template="ads7950", trigger="t0")
    _write(fake, "buffer0/in_voltage0_en", "1\n")
    _write(fake, "trigger/current_trigger", "other\n")
    _write(fake, "buffer0/enable", "1\n")
    wait_for(lambda: fake.errors, 2, "the refusal")
    assert "no trigger named 'other'" in fake.errors[0]
    assert _read(fake, "buffer0/enable") == "0\n"


def test_the_former_module_re_exports_the_package():
    """sims.iio_tree was the whole twin; its names now come from sims.iio's modules."""
    import sims.iio_tree as former
    from sims.iio import ads1015, ads7950, hrtimer, templates, tree

    assert former.FakeIioDevice is tree.FakeIioDevice
    assert former.TEMPLATES == templates.TEMPLATES == ("ads1015", "mcp3008", "ads7950",
                                                      "ads7954", "ads7958")
    assert former.ads1015_conv_time_us is ads1015.ads1015_conv_time_us
    assert former.ADS7950_STAMP_LAG_NS == ads7950.ADS7950_STAMP_LAG_NS
    assert former.parse_hrtimer_rate is hrtimer.parse_hrtimer_rate
    assert former.kstrtobool is tree.kstrtobool
    assert all(hasattr(former, name) for name in former.__all__)


def test_a_watermark_queues_scans_a_watermark_at_a_time_each_stamped_at_its_instant(make):
    """buffer0/watermark 5 at 250 SPS: a poll()ing reader wakes at 5 queued scans
    (iio_buffer_ready), so the twin queues them 5 at a time, never 1 to 4, and each keeps its
    own conversion instant: the stamps are 4 ms apart, whenever the batch was written."""
    clock = SharedClock()
    fake = make(sampling_frequency=250, clock=clock)
    clock.twins.append(fake)
    fd = os.open(fake.char_device, os.O_RDONLY | os.O_NONBLOCK)
    try:
        _write(fake, "buffer0/watermark", "5\n")
        _enable(fake, ["voltage0"], clock="monotonic", length=64)
        queued, data = [], b""
        for _ in range(50):                 # 50 ms in 1 ms steps, read as soon as readable
            clock.sleep(0.001)
            queued.append(fake.queued_scans)
            if select.select([fd], [], [], 0)[0]:
                data += os.read(fd, 16 * 64)
    finally:
        os.close(fd)
    assert set(queued) == {0, 5}            # readable only at 5 queued, then read at once
    stamps = [stamp for _, stamp in struct.iter_unpack("=h6xq", data)]
    assert len(stamps) == 10
    assert [b - a for a, b in zip(stamps, stamps[1:], strict=False)] == [4_000_000] * 9
    assert fake.pushed_scans == 10 and fake.dropped_scans == 0 and fake.errors == []


@pytest.mark.parametrize(("written", "shown", "error"), [
    ("0\n", "1\n", True),          # iio_buffer_store_watermark: EINVAL
    ("64\n", "16\n", False),       # above the length (16): the length lowers it
])
def test_a_watermark_the_kernel_would_not_keep_is_undone(make, written, shown, error):
    clock = SharedClock()
    fake = make(clock=clock)
    clock.twins.append(fake)
    _write(fake, "buffer0/watermark", written)
    _enable(fake, ["voltage0"], length=16)
    clock.sleep(0.02)
    assert _read(fake, "buffer0/watermark") == shown
    assert bool(fake.errors) == error


def test_push_many_queues_what_fits_in_one_write(tmp_path):
    from sims.iio.kfifo import CharDevice

    dev = CharDevice.create(str(tmp_path / "fifo"))
    try:
        assert dev.push_many([b"a" * 16] * 3, limit_bytes=40) == 2    # room for two
        assert dev.queued_bytes() == 32
        assert dev.push_many([b"b" * 16], limit_bytes=40) == 0
    finally:
        dev.remove()
