"""Linux IIO backend: device lookup, a hand-made tree of plain files, and the driver against
the fake IIO tree (one-shot, buffered, device gone and back). The scan codec has its own
tests (test_iio_scan.py)."""

import errno
import os
import time

import pytest

from drivers.adc.iio import (
    UNKNOWN_RAW_MAX,
    IioAdc,
    errno_error,
    find_device,
)
from drivers.errors import DeviceNotFound, ProtocolError, TransportError
from sims.analog import AnalogInputs
from sims.iio_tree import FakeIioDevice
from tests.conftest import SharedClock, wait_for

ADS_LSB_V = 2.048 / 32768          # PGA +-2.048 V (gain index 2)
MCP_LSB_V = 3.3 / 1024


def test_the_codec_names_stay_importable_from_the_backend_module():
    """Other modules (the PSD stream session, bench) import these from drivers.adc.iio."""
    from drivers.adc import iio, iio_scan, iio_sysfs

    for name in ("ColumnDecoder", "ScanElement", "ScanLayout", "ScanType", "parse_scan_type"):
        assert getattr(iio, name) is getattr(iio_scan, name)
    for name in ("IIO_ROOT", "UNKNOWN_RAW_MAX", "UNKNOWN_RAW_MIN", "errno_error", "find_device"):
        assert getattr(iio, name) is getattr(iio_sysfs, name)
    assert iio.READ_SCANS > 0


# --- finding devices ------------------------------------------------------------------------


def _device(root, entry, name):
    path = root / entry
    path.mkdir(parents=True)
    (path / "name").write_text(f"{name}\n")
    return str(path)


def test_find_device_by_name_lowest_number_first(tmp_path):
    _device(tmp_path, "iio:device0", "mcp3008")
    _device(tmp_path, "iio:device10", "ads1015")
    second = _device(tmp_path, "iio:device2", "ads1015")
    _device(tmp_path, "trigger0", "ads1015")
    assert find_device("ads1015", str(tmp_path)) == second
    assert find_device("iio:device10", str(tmp_path)) == str(tmp_path / "iio:device10")


def test_find_device_not_found_lists_what_is_there(tmp_path):
    _device(tmp_path, "iio:device0", "mcp3008")
    _device(tmp_path, "iio:device1", "ads1015")
    with pytest.raises(DeviceNotFound, match=r"found: iio:device0 \(mcp3008\), "
                                             r"iio:device1 \(ads1015\)"):
        find_device("bmp280", str(tmp_path))
    with pytest.raises(DeviceNotFound, match="iio:device7"):
        find_device("iio:device7", str(tmp_path))
    with pytest.raises(DeviceNotFound, match="does not exist"):
        find_device("ads1015", str(tmp_path / "absent"))


# --- a hand-made tree: offsets, bad content, error translation ------------------------------


def _plain_device(tmp_path, raw="100", offset="-10", scale="2.5"):
    path = tmp_path / "iio:device0"
    path.mkdir()
    (path / "name").write_text("adc\n")
    (path / "in_voltage0_raw").write_text(f"{raw}\n")
    if offset is not None:
        (path / "in_voltage0_offset").write_text(f"{offset}\n")
    if scale is not None:
        (path / "in_voltage_scale").write_text(f"{scale}\n")
    return path


def test_offset_and_shared_scale(tmp_path):
    _plain_device(tmp_path)
    adc = IioAdc("adc", iio_root=str(tmp_path))
    adc.open()
    sample = adc.read("voltage0")
    assert sample.raw == 100
    assert sample.volts == pytest.approx((100 - 10) * 2.5 / 1000)
    assert not sample.saturated and adc.scale("voltage0").raw_max == UNKNOWN_RAW_MAX
    assert adc.max_rate_sps == float("inf")          # no sampling_frequency: on demand
    with pytest.raises(ValueError, match="no channel 'voltage5'"):
        adc.read("voltage5")
    adc.close()


def test_bits_give_the_code_range_of_a_driver_without_scan_elements(tmp_path):
    _plain_device(tmp_path, raw="1023", offset=None)
    adc = IioAdc("adc", iio_root=str(tmp_path), bits=10)
    adc.open()
    assert adc.read("voltage0").saturated
    assert adc.scale("voltage0").raw_max == 1023


def test_non_integer_raw_is_a_protocol_error(tmp_path):
    _plain_device(tmp_path, raw="12a")
    adc = IioAdc("adc", iio_root=str(tmp_path))
    adc.open()
    with pytest.raises(ProtocolError, match="not an integer"):
        adc.read("voltage0")


def test_missing_scale_is_a_protocol_error_at_open(tmp_path):
    _plain_device(tmp_path, scale=None)
    adc = IioAdc("adc", iio_root=str(tmp_path))
    with pytest.raises(ProtocolError, match="no scale for voltage0"):
        adc.open()
    with pytest.raises(TransportError, match="not open"):
        adc.read("voltage0")


def test_errno_translation():
    def err(code):
        return OSError(code, os.strerror(code))
    assert isinstance(errno_error("p", err(errno.ENODEV)), DeviceNotFound)
    assert isinstance(errno_error("p", err(errno.ENOENT)), DeviceNotFound)
    busy = errno_error("p", err(errno.EBUSY))
    assert type(busy) is TransportError and "buffered capture is running" in str(busy)
    assert type(errno_error("p", err(errno.EIO))) is TransportError
    assert isinstance(errno_error("p", err(errno.EINVAL), written="3"), ValueError)
    assert type(errno_error("p", err(errno.EINVAL))) is TransportError


def test_stream_needs_a_buffer(tmp_path):
    _plain_device(tmp_path)
    adc = IioAdc("adc", iio_root=str(tmp_path))
    adc.open()
    with pytest.raises(ValueError, match="no buffered capture"):
        adc.start_stream(("voltage0",), 100)


# --- against the fake tree ------------------------------------------------------------------

VOLTS = (1.0, 0.25, 1.5, 0.5)


@pytest.fixture
def pins():
    inputs = AnalogInputs(seed=3)
    for pin, volts in enumerate(VOLTS):
        inputs.connect(pin, lambda mono_ns, v=volts: v)
    return inputs


@pytest.fixture
def ads(tmp_path, pins):
    with FakeIioDevice(str(tmp_path / "iio"), str(tmp_path / "dev"), pins) as fake:
        yield fake


@pytest.fixture
def mcp(tmp_path, pins):
    with FakeIioDevice(str(tmp_path / "iio"), str(tmp_path / "dev"), pins, template="mcp3008",
                       device_number=1) as fake:
        yield fake


def _adc(fake, **kwargs):
    return IioAdc(fake.template, iio_root=fake.root, dev_dir=fake.dev_dir, **kwargs)


@pytest.fixture
def open_adc():
    opened = []

    def make(fake, **kwargs):
        adc = _adc(fake, **kwargs)
        adc.open()
        opened.append(adc)
        return adc

    yield make
    for adc in opened:
        adc.close()


def test_ads1015_one_shot_single_ended_and_differential(ads, open_adc):
    adc = open_adc(ads)
    assert adc.channels() == ("voltage0", "voltage1", "voltage2", "voltage3",
                              "voltage0-voltage1", "voltage0-voltage3", "voltage1-voltage3",
                              "voltage2-voltage3")
    assert "iio:device0" in adc.description and adc.max_rate_sps == 128
    expected = {"voltage0": 1.0, "voltage1": 0.25, "voltage2": 1.5, "voltage3": 0.5,
                "voltage0-voltage1": 0.75, "voltage0-voltage3": 0.5,
                "voltage1-voltage3": -0.25, "voltage2-voltage3": 1.0}
    for channel, volts in expected.items():
        before = time.monotonic_ns()
        sample = adc.read(channel)
        assert sample.volts == pytest.approx(volts, abs=ADS_LSB_V), channel
        assert not sample.saturated
        assert before <= sample.stamp_mono_ns <= time.monotonic_ns()
    scale = adc.scale("voltage0")
    assert (scale.scale_v, scale.raw_min, scale.raw_max) == (ADS_LSB_V, -32768, 32767)


def test_ads1015_stuck_pin_saturates_and_unplugged_pin_reads_zero(ads, pins, open_adc):
    adc = open_adc(ads)
    pins.stick(0)
    stuck = wait_for(lambda: (s := adc.read("voltage0")).saturated and s, 2, "a stuck code")
    assert stuck.raw == 32767 and stuck.volts == pytest.approx(2.048, abs=ADS_LSB_V)
    pins.stick(1, -5.0)
    low = wait_for(lambda: (s := adc.read("voltage1")).saturated and s, 2, "a bottom code")
    assert low.raw == -32768
    pins.unplug(2)
    floating = wait_for(lambda: abs((s := adc.read("voltage2")).volts) < 0.02 and s, 2,
                        "the floating pin")
    assert not floating.saturated


def test_sampling_frequency_is_set_and_checked(ads, open_adc):
    adc = open_adc(ads, sampling_frequency=860)
    assert adc.max_rate_sps == 860
    with open(os.path.join(ads.path, "in_voltage2-voltage3_sampling_frequency")) as handle:
        assert handle.read() == "860\n"
    with pytest.raises(ValueError, match="allows 8 16 32 64 128 250 475 860"):
        open_adc(ads, sampling_frequency=100)


def test_mcp3008_shared_scales(mcp, open_adc):
    adc = open_adc(mcp)
    assert len(adc.channels()) == 16
    assert adc.scale("voltage3").scale_v == pytest.approx(MCP_LSB_V)
    assert adc.scale("voltage1-voltage0").scale_v == pytest.approx(MCP_LSB_V)  # in_voltage-voltage
    assert adc.read("voltage0").volts == pytest.approx(1.0, abs=MCP_LSB_V)
    assert adc.read("voltage2-voltage3").volts == pytest.approx(1.0, abs=MCP_LSB_V)
    assert adc.read("voltage1-voltage0").raw == 0       # pseudo-differential: no negative codes
    assert adc.read("voltage6").volts == pytest.approx(0.0, abs=0.01)   # unconnected: floats
    assert not adc.read("voltage0").saturated


def test_mcp3008_saturation_needs_bits(mcp, pins, open_adc):
    adc = open_adc(mcp, bits=10)
    pins.stick(4)
    sample = wait_for(lambda: (s := adc.read("voltage4")).saturated and s, 2, "a top code")
    assert sample.raw == 1023


def _collect(adc, count, timeout_s=5.0):
    samples = []
    deadline = time.monotonic() + timeout_s
    while len(samples) < count:
        if time.monotonic() > deadline:
            pytest.fail(f"only {len(samples)} of {count} samples in {timeout_s} s")
        samples += adc.read_stream(0.1)
    return samples


def test_buffered_capture_at_860_sps(tmp_path, pins, open_adc):
    clock = SharedClock()       # the twin's scans on a clock the test moves: each on time
    with FakeIioDevice(str(tmp_path / "iio"), str(tmp_path / "dev"), pins,
                       clock=clock) as ads:
        clock.twins.append(ads)
        adc = open_adc(ads, trigger="hrtimer0")
        adc.start_stream(("voltage0",), 860)
        started = clock()
        clock.sleep(0.25)
        samples = []
        while chunk := adc.read_stream(0):
            samples += chunk
        # every scan of the 0.25 s, none lost, each stamped at its instant: spaced 1/rate
        assert [s.stamp_mono_ns for s in samples] == [started + round(k * 1e9 / 860)
                                                      for k in range(1, 216)]
        assert {s.channel for s in samples} == {"voltage0"}
        assert all(abs(s.volts - 1.0) <= ADS_LSB_V and not s.saturated for s in samples)
        with open(os.path.join(ads.path, "current_timestamp_clock")) as handle:
            assert handle.read().strip() == "monotonic"
        adc.stop_stream()
        clock.sleep(0.01)
        assert not ads.capturing


def test_realtime_stamps_are_mapped_to_monotonic(ads, open_adc):
    """A kernel without current_timestamp_clock stamps with CLOCK_REALTIME."""
    os.unlink(os.path.join(ads.path, "current_timestamp_clock"))
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage3",), 250)
    samples = _collect(adc, 5)
    assert abs(time.monotonic_ns() - samples[-1].stamp_mono_ns) < 0.5e9
    assert samples[-1].volts == pytest.approx(0.5, abs=ADS_LSB_V)


def test_trigger_rate_is_set_when_the_trigger_has_one(ads, open_adc, tmp_path):
    trigger = tmp_path / "iio" / "trigger0"
    trigger.mkdir()
    (trigger / "name").write_text("hrtimer0\n")
    (trigger / "sampling_frequency").write_text("100\n")
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage0-voltage1",), 475)
    assert (trigger / "sampling_frequency").read_text() == "475\n"
    with open(os.path.join(ads.path, "trigger", "current_trigger")) as handle:
        assert handle.read() == "hrtimer0\n"
    samples = _collect(adc, 3)
    assert samples[0].volts == pytest.approx(0.75, abs=ADS_LSB_V)


def test_two_channels_are_refused_clearly(ads, open_adc):
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage0", "voltage1"), 860)
    wait_for(lambda: ads.errors, 2, "the twin to refuse the scan")
    assert "one channel at a time" in ads.errors[0]
    with pytest.raises(TransportError, match="switched off behind our back"):
        _collect(adc, 1, timeout_s=2)


def test_a_stream_without_trigger_is_refused(ads, open_adc):
    adc = open_adc(ads)
    adc.start_stream(("voltage0",), 128)
    wait_for(lambda: ads.errors, 2, "the twin to refuse the scan")
    assert "no trigger" in ads.errors[0]
    with pytest.raises(TransportError, match="without its trigger"):
        _collect(adc, 1, timeout_s=2)


def test_restarting_a_stream_left_running(ads, open_adc):
    """A stream left enabled (by a crashed process) is disabled before reconfiguring."""
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage0",), 860)
    _collect(adc, 2)
    other = open_adc(ads, trigger="hrtimer0")
    adc.stop_stream()
    with open(os.path.join(ads.path, "buffer0", "enable"), "w") as handle:
        handle.write("1\n")                      # as a crashed process leaves it
    other.start_stream(("voltage2",), 250)
    samples = _collect(other, 20)
    assert samples[-1].channel == "voltage2"
    assert samples[-1].volts == pytest.approx(1.5, abs=ADS_LSB_V)
    assert ads.errors == []


def test_a_quick_restart_on_another_channel_reads_only_the_new_channel(ads, open_adc):
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage0",), 860)
    wait_for(lambda: ads.queued_scans >= 5, 2, "unread scans")
    adc.stop_stream()                             # with scans left unread
    adc.start_stream(("voltage3",), 860)
    samples = _collect(adc, 50)
    assert all(s.volts == pytest.approx(0.5, abs=ADS_LSB_V) for s in samples)
    assert all(s.channel == "voltage3" for s in samples)


def test_fifo_overrun_when_not_reading(ads, open_adc):
    adc = open_adc(ads, trigger="hrtimer0", buffer_length=16)
    adc.start_stream(("voltage0",), 860)
    wait_for(lambda: ads.dropped_scans > 10, 3, "scans to be dropped")
    assert ads.queued_scans == 16
    samples = adc.read_stream(1.0)
    assert len(samples) == 16                     # the full kfifo, nothing more
    stamps = [s.stamp_mono_ns for s in samples]
    assert stamps == sorted(stamps)


def test_read_after_remove_and_open_after_restore(ads, open_adc):
    adc = open_adc(ads)
    assert adc.read("voltage0").volts == pytest.approx(1.0, abs=ADS_LSB_V)
    ads.remove()
    with pytest.raises(DeviceNotFound):
        adc.read("voltage0")
    with pytest.raises(DeviceNotFound, match="found: none"):
        adc.open()
    ads.restore(device_number=3)
    adc.open()
    assert "iio:device3" in adc.description
    assert adc.read("voltage0").volts == pytest.approx(1.0, abs=ADS_LSB_V)


def test_stream_ends_with_device_not_found_when_the_device_goes(ads, open_adc):
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage0",), 860)
    _collect(adc, 2)
    ads.remove()
    with pytest.raises(DeviceNotFound, match="went away"):
        _collect(adc, 10_000, timeout_s=3)
    adc.close()                                   # enable is gone: closing still works


def test_a_one_shot_read_during_a_capture_is_a_busy_device(ads, open_adc):
    adc = open_adc(ads, trigger="hrtimer0")
    adc.start_stream(("voltage0",), 860)
    _collect(adc, 1)
    with pytest.raises(TransportError, match="busy"):
        adc.read("voltage3")
    adc.stop_stream()
    assert adc.read("voltage3").volts == pytest.approx(VOLTS[3], abs=1e-3)


def test_a_poll_driven_stream_is_woken_a_watermark_at_a_time_and_loses_no_scan(
        tmp_path, pins, open_adc):
    """watermark_s 0.02 at 250 SPS: buffer0/watermark 5, so the reader wakes once per 5
    scans (the twin queues them 5 at a time, as poll() would wake for them), and every scan is
    read with its own stamp, 4 ms apart; without it the kernel's default of 1 is written."""
    clock = SharedClock()
    with FakeIioDevice(str(tmp_path / "iio"), str(tmp_path / "dev"), pins,
                       clock=clock) as ads:
        clock.twins.append(ads)
        adc = open_adc(ads, trigger="hrtimer0")
        adc.start_stream(("voltage0",), 250, watermark_s=0.02)
        watermark = os.path.join(ads.path, "buffer0", "watermark")
        with open(watermark) as handle:
            assert handle.read() == "5\n"
        started = clock()
        wakes, samples = 0, []
        for _ in range(200):                # 0.2 s in 1 ms steps
            clock.sleep(0.001)
            if chunk := adc.read_stream(0):
                wakes += 1
                samples += chunk
        assert wakes == 10
        assert [s.stamp_mono_ns for s in samples] == [started + 4_000_000 * k
                                                      for k in range(1, 51)]
        adc.start_stream(("voltage0",), 250)
        with open(watermark) as handle:
            assert handle.read() == "1\n"
        adc.stop_stream()
