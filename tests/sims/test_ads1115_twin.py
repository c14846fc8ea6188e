"""The fake I2C bus and the emulated ADS1115, driven through raw smbus2 calls."""

from __future__ import annotations

import errno
import threading
import time

import pytest
import smbus2

from drivers.adc import ads1115_codec as codec
from drivers.adc.i2c import open_i2c_bus
from drivers.errors import DeviceNotFound
from sims.ads1115_twin import EmulatedAds1115, FakeSMBus, published_buses
from sims.analog import AnalogInputs
from tests.conftest import wait_for

ADDR = 0x48
CONFIG = codec.REG_CONFIG


class ManualClock:
    def __init__(self, start_ns: int = 7_000_000_000) -> None:
        self.now_ns = start_ns

    def __call__(self) -> int:
        return self.now_ns


@pytest.fixture(autouse=True)
def _no_bus_left_published():
    yield
    assert published_buses() == ()


@pytest.fixture
def pins() -> AnalogInputs:
    pins = AnalogInputs()
    pins.connect(0, lambda t: 1.0)
    pins.connect(1, lambda t: 0.25)
    return pins


@pytest.fixture
def bus():
    with FakeSMBus() as bus:
        yield bus


def start_word(channel: str = "voltage0", full_scale_v: float = 4.096, rate: int = 860) -> int:
    return codec.Ads1115Config.for_single_shot(channel, full_scale_v, rate).encode()


def write_config(bus: FakeSMBus, word: int) -> None:
    bus.write_i2c_block_data(ADDR, CONFIG, codec.word_to_bytes(word))


def read_register(bus: FakeSMBus, register: int) -> int:
    return codec.bytes_to_word(bus.read_i2c_block_data(ADDR, register, 2))


def os_idle(bus: FakeSMBus) -> bool:
    return bool(read_register(bus, CONFIG) & codec.OS_BIT)


def test_registers_after_reset(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins))
    assert read_register(bus, codec.REG_CONFIG) == 0x8583
    assert read_register(bus, codec.REG_LO_THRESH) == 0x8000
    assert read_register(bus, codec.REG_HI_THRESH) == 0x7FFF
    assert read_register(bus, codec.REG_CONVERSION) == 0


def test_pointer_register_selects_what_later_reads_return(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins))
    bus.write_byte(ADDR, codec.REG_HI_THRESH)       # the pointer byte alone
    assert [bus.read_byte(ADDR), bus.read_byte(ADDR)] == [0x7F, 0x7F]   # MSB each time
    write = smbus2.i2c_msg.write(ADDR, [codec.REG_LO_THRESH])
    read = smbus2.i2c_msg.read(ADDR, 2)
    bus.i2c_rdwr(write, read)
    assert list(read) == [0x80, 0x00]
    bus.write_i2c_block_data(ADDR, codec.REG_LO_THRESH, [0x12, 0x34])
    bus.write_i2c_block_data(ADDR, codec.REG_HI_THRESH, [0x56, 0x78])
    assert read_register(bus, codec.REG_LO_THRESH) == 0x1234
    assert read_register(bus, codec.REG_HI_THRESH) == 0x5678


def test_smbus_word_transfers_are_byte_swapped(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins))
    # the trap: SMBus words are little-endian on the wire, the ADS1115 is big-endian
    assert bus.read_word_data(ADDR, CONFIG) == 0x8385
    bus.write_word_data(ADDR, codec.REG_LO_THRESH, 0x1234)
    assert bus.read_i2c_block_data(ADDR, codec.REG_LO_THRESH, 2) == [0x34, 0x12]
    assert bus.read_byte_data(ADDR, codec.REG_HI_THRESH) == 0x7F


@pytest.mark.parametrize("rate", [8, 860])
def test_os_reads_busy_for_exactly_one_period_on_a_manual_clock(pins, rate):
    clock = ManualClock()
    chip = EmulatedAds1115(pins, clock_error=0.03, clock=clock)
    with FakeSMBus() as bus:
        bus.attach(ADDR, chip)
        write_config(bus, start_word(rate=rate))
        period = round(1e9 / rate * 1.03)
        assert chip.period_ns(codec.dr_code(rate)) == period
        assert not os_idle(bus)
        clock.now_ns += period - 1
        assert not os_idle(bus)
        clock.now_ns += 1
        assert os_idle(bus)
        assert chip.last_end_ns == clock.now_ns


@pytest.mark.parametrize("rate", [8, 860])
def test_os_reads_busy_for_the_conversion_time_on_the_real_clock(bus, pins, rate):
    clock_error = 0.03
    bus.attach(ADDR, EmulatedAds1115(pins, clock_error=clock_error))
    period_ns = 1e9 / rate * (1 + clock_error)
    started = time.monotonic_ns()
    write_config(bus, start_word(rate=rate))
    idle = os_idle(bus)
    assert not idle or time.monotonic_ns() - started >= period_ns    # busy unless we stalled
    wait_for(lambda: os_idle(bus), timeout=2.0, what="OS = 1")
    elapsed = time.monotonic_ns() - started
    assert elapsed >= period_ns - 1_000    # 1 us for rounding
    assert codec.to_signed(read_register(bus, codec.REG_CONVERSION)) == 8000  # 1 V


def test_the_sample_is_the_input_at_the_end_of_the_conversion(pins):
    clock = ManualClock(start_ns=0)
    pins.connect(0, lambda t: t / 1e9)       # a 1 V/s ramp
    chip = EmulatedAds1115(pins, clock=clock)
    with FakeSMBus() as bus:
        bus.attach(ADDR, chip)
        clock.now_ns = 1_000_000_000
        write_config(bus, start_word(rate=8))
        clock.now_ns += 62_500_000
        write_config(bus, start_word("voltage1", rate=8))   # OS=1 while busy: no effect
        clock.now_ns += 200_000_000
        code = codec.to_signed(read_register(bus, codec.REG_CONVERSION))
    assert code * codec.lsb_volts(1) == pytest.approx(1.125, abs=125e-6)   # at 1 s + 1/8 s


def test_continuous_mode_keeps_converting(pins):
    clock = ManualClock(start_ns=0)
    pins.connect(0, lambda t: t / 1e9)
    chip = EmulatedAds1115(pins, clock=clock)
    continuous = codec.Ads1115Config(os=False, mux=4, pga=1, single_shot=False,
                                       dr=codec.dr_code(8)).encode()
    with FakeSMBus() as bus:
        bus.attach(ADDR, chip)
        write_config(bus, continuous)
        clock.now_ns = 437_500_000               # 3.5 periods
        assert not os_idle(bus)                  # always converting
        code = codec.to_signed(read_register(bus, codec.REG_CONVERSION))
        assert code * 125e-6 == pytest.approx(0.375, abs=125e-6)    # the 3rd, at 375 ms
        assert chip.conversions == 3
        # a new MUX takes effect after the conversion in progress (ends at 500 ms)
        pins.connect(1, lambda t: 0.25)
        write_config(bus, continuous & ~(0b111 << codec.MUX_SHIFT) | 5 << codec.MUX_SHIFT)
        clock.now_ns = 550_000_000
        code = codec.to_signed(read_register(bus, codec.REG_CONVERSION))
        assert code * 125e-6 == pytest.approx(0.5, abs=125e-6)      # still AIN0, at 500 ms
        clock.now_ns = 625_000_000
        code = codec.to_signed(read_register(bus, codec.REG_CONVERSION))
        assert code * 125e-6 == pytest.approx(0.25, abs=125e-6)     # AIN1 now


@pytest.mark.parametrize("pga", range(6))
def test_lsb_per_pga_and_clipping(bus, pins, pga):
    full_scale = codec.PGA_FULL_SCALE_V[pga]
    lsb = full_scale / 32768
    chip = EmulatedAds1115(pins, time_scale=0)
    bus.attach(ADDR, chip)

    def convert(channel: str) -> int:
        write_config(bus, start_word(channel, full_scale))
        assert os_idle(bus)                      # time_scale 0: done at once
        return codec.to_signed(read_register(bus, codec.REG_CONVERSION))

    pins.connect(0, lambda t: 1234 * lsb)
    assert convert("voltage0") == 1234
    pins.connect(0, lambda t: full_scale * 1.5)
    assert convert("voltage0") == 0x7FFF
    pins.connect(0, lambda t: -0.1)
    assert convert("voltage0") == 0                          # single-ended: not below 0
    pins.connect(1, lambda t: full_scale * 2)
    assert convert("voltage0-voltage1") == -0x8000
    pins.connect(3, lambda t: 0.05)
    pins.connect(1, lambda t: 0.05 + 1000 * lsb)
    assert convert("voltage1-voltage3") == 1000
    pins.connect(1, lambda t: 0.05 - 1000 * lsb)
    assert convert("voltage1-voltage3") == -1000


def test_nack_fault_and_missing_addresses(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins))
    bus.nack(2)
    for _ in range(2):
        with pytest.raises(OSError) as info:
            read_register(bus, CONFIG)
        assert info.value.errno == errno.EREMOTEIO
    assert read_register(bus, CONFIG) == 0x8583
    with pytest.raises(OSError) as info:
        bus.read_byte(0x49)
    assert info.value.errno == errno.EREMOTEIO
    chip = bus.detach(ADDR)
    with pytest.raises(OSError):
        read_register(bus, CONFIG)
    bus.attach(ADDR, chip)
    assert read_register(bus, CONFIG) == 0x8583


def test_enxio_can_be_chosen(pins):
    with FakeSMBus(nack_errno=errno.ENXIO) as bus, pytest.raises(OSError) as info:
        bus.read_byte(0x48)
    assert info.value.errno == errno.ENXIO


def test_hang_keeps_os_busy_until_released(pins):
    clock = ManualClock()
    chip = EmulatedAds1115(pins, clock=clock)
    with FakeSMBus() as bus:
        bus.attach(ADDR, chip)
        chip.hang()
        write_config(bus, start_word(rate=860))
        clock.now_ns += 10**9
        assert not os_idle(bus)
        chip.hang(False)
        assert not os_idle(bus)                   # the conversion starts over
        clock.now_ns += chip.period_ns(7)
        assert os_idle(bus)


def test_general_call_reset(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins))
    write_config(bus, 0x4283)
    assert read_register(bus, CONFIG) & 0x7FFF == 0x4283
    bus.write_byte(0x00, 0x06)
    assert read_register(bus, CONFIG) == 0x8583


def test_time_scale_zero_is_instant(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins, time_scale=0))
    write_config(bus, start_word(rate=8))
    assert os_idle(bus)
    assert codec.to_signed(read_register(bus, codec.REG_CONVERSION)) == 8000


def test_published_bus_handles(pins):
    owner = FakeSMBus()
    owner.attach(ADDR, EmulatedAds1115(pins))
    url = owner.publish("twin")
    assert url == "sim-i2c://twin" and published_buses() == ("twin",)
    with pytest.raises(ValueError, match="already published"):
        FakeSMBus().publish("twin")
    handle = open_i2c_bus(url)
    assert handle.read_i2c_block_data(ADDR, CONFIG, 2) == [0x85, 0x83]
    handle.close()                               # closes the handle only
    with pytest.raises(OSError):
        handle.read_byte(ADDR)
    other = open_i2c_bus(url)
    owner.close()                                # the adapter goes away
    assert published_buses() == ()
    with pytest.raises(OSError) as info:
        other.read_byte(ADDR)
    assert info.value.errno == errno.ENODEV
    other.close()
    with pytest.raises(DeviceNotFound, match="sim-i2c://twin"):
        open_i2c_bus(url)


def test_block_limits_like_smbus2(bus, pins):
    bus.attach(ADDR, EmulatedAds1115(pins))
    with pytest.raises(ValueError):
        bus.read_i2c_block_data(ADDR, CONFIG, 33)
    with pytest.raises(ValueError):
        bus.write_i2c_block_data(ADDR, CONFIG, [0] * 33)
    with pytest.raises(ValueError):
        bus.write_byte_data(ADDR, CONFIG, 256)


def test_faults_from_another_thread_while_reading(bus, pins):
    chip = EmulatedAds1115(pins, time_scale=0)
    bus.attach(ADDR, chip)
    stop = threading.Event()
    errors: list[BaseException] = []
    good = [0]

    def reader() -> None:
        while not stop.is_set():
            try:
                write_config(bus, start_word())
                if os_idle(bus):
                    code = codec.to_signed(read_register(bus, codec.REG_CONVERSION))
                    assert code in (0, 8000)      # 0: the chip was re-attached after reset
                    good[0] += 1
            except OSError as exc:
                if exc.errno != errno.EREMOTEIO:
                    errors.append(exc)
            except Exception as exc:
                errors.append(exc)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for thread in threads:
        thread.start()
    try:
        for _ in range(200):
            bus.nack(1)
            bus.detach(ADDR)
            bus.attach(ADDR, chip)
        wait_for(lambda: good[0] > 100, timeout=10, what="reads between faults")
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=5)
    assert errors == []
