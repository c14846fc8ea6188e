"""The fake IIO tree on its own: the files the kernel drivers make, live values, the packed
scans on the FIFO read with plain os calls (no driver code), refusals, removal."""

import os
import select
import struct
import sys
import time

import pytest

from sims.analog import AnalogInputs
from sims.iio_tree import FakeIioDevice, format_fractional_log2, kstrtobool
from tests.conftest import wait_for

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


def _read(fake, relative):
    with open(os.path.join(fake.path, relative)) as handle:
        return handle.read()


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
    assert not [n for n in os.listdir(os.path.dirname(fake.path)) if n.startswith(".")]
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


def test_raw_files_follow_the_source_and_are_never_torn(make, level):
    fake = make(sampling_frequency=860, file_rate_hz=500)
    level.volts = 0.5
    wait_for(lambda: _read(fake, "in_voltage0_raw") == "8000\n", 2, "the new code")
    values = set()
    reads = 0
    deadline = time.monotonic() + 5
    while len(values) < 20 or reads < 2000:
        assert time.monotonic() < deadline, f"{len(values)} codes in {reads} reads"
        level.volts = 0.001 * (reads % 500)
        text = _read(fake, "in_voltage0_raw")
        values.add(int(text))            # a torn or empty read would not parse
        assert text.endswith("\n")
        reads += 1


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
    fake.restore()
    with pytest.raises(ValueError, match="remove"):
        fake.restore()
    fake.remove()
    fake.restore(device_number=5)
    assert fake.path.endswith("iio:device5") and os.path.exists(fake.char_device)
    assert _read(fake, "in_voltage0_scale") == "0.062500000\n"      # power-on settings
    assert _read(fake, "in_voltage0_raw") == "16000\n"
    assert _read(fake, "buffer0/enable") == "0\n"


def test_constructor_checks():
    pins = AnalogInputs()
    with pytest.raises(ValueError, match="unknown IIO template"):
        FakeIioDevice("r", "d", pins, template="ad7091")
    with pytest.raises(ValueError, match="8, 16, 32"):
        FakeIioDevice("r", "d", pins, sampling_frequency=100)
