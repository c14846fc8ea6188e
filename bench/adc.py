"""ADC backends and the PSD daemon: samples per second through each backend against the
converter's own rate, and daemon CPU with two pulsed PSDs at 100 Hz.

* Backends against their twins: ADS1115 single-shot at 860 SPS (the chip's top rate) on a
  400 kHz bus; the same driver with instant conversions, no wire time and no sleeps (the
  driver's own capacity, which must be >= 10x the 860 SPS it will ever get); MCP3008 at
  1 MHz (its clock allows 41 667 three-byte reads a second); IIO one-shot reads of the same
  channel (the fake tree served by another process); IIO buffered capture at 860 SPS; the
  scan decoder alone.
* Daemon CPU: two PSD heads with pulsed emitters at 100 Hz on one ADS7950 captured through
  the kernel's IIO triggered buffer (`percept sim` serves the tree and writes the scans: the
  twin runs in another process; the daemon switches emitters and sorts stamped scans: two
  wake-ups a cycle with the emitters together, three in turn). Then the one-shot path: the
  same heads on one MCP3008 read through IIO sysfs, where every read waits for the twin's
  hand-off through a FIFO, pulsed and
  continuous; and against a tree of plain files that answers at once (the daemon's own
  cost, as with polled SPI). Baseline: the same daemon with no devices, and the CPU one
  timer wake-up costs on this machine (the floor under every paced read).
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tempfile
import time

from bench.common import ROOT, free_port, measure_daemon, percept, stop
from drivers.adc.ads1115 import Ads1115Adc
from drivers.adc.iio import IioAdc, ScanLayout, parse_scan_type
from drivers.adc.mcp3008 import Mcp3008Adc
from sims.ads1115_twin import EmulatedAds1115, FakeSMBus
from sims.analog import AnalogInputs
from sims.iio_tree import FakeIioDevice
from sims.mcp3008_twin import EmulatedMcp3008, FakeSpiDev

WINDOW_S = 2.0


def _pins() -> AnalogInputs:
    pins = AnalogInputs(seed=1)
    pins.connect(0, lambda t: 1.234)
    return pins


def _rate(read, window_s: float = WINDOW_S) -> float:
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < window_s:
        read()
        n += 1
    return n / (time.perf_counter() - start)


def ads1115(time_scale: float, clock_hz: int, no_sleep: bool) -> float:
    bus = FakeSMBus(clock_hz=clock_hz)
    bus.attach(0x48, EmulatedAds1115(_pins(), time_scale=time_scale))
    name = f"bench-{os.getpid()}-{time_scale}-{clock_hz}"
    url = bus.publish(name)
    kwargs = {"sleep": lambda s: None} if no_sleep else {}
    adc = Ads1115Adc(url, data_rate_sps=860, **kwargs)
    try:
        adc.open()
        return _rate(lambda: adc.read("voltage0"))
    finally:
        adc.close()
        bus.close()


def mcp3008() -> float:
    dev = FakeSpiDev(EmulatedMcp3008(_pins(), vref_v=3.3))
    url = dev.publish(f"bench-{os.getpid()}")
    adc = Mcp3008Adc(url, vref_v=3.3, speed_hz=1_000_000)
    try:
        adc.open()
        return _rate(lambda: adc.read("voltage0"))
    finally:
        adc.close()
        dev.close()


TREE_SERVER = """
import sys
from sims.analog import AnalogInputs
from sims.iio_tree import FakeIioDevice
pins = AnalogInputs(1)
pins.connect(0, lambda t: 1.234)
with FakeIioDevice(sys.argv[1] + "/sys", sys.argv[1] + "/dev", pins, sampling_frequency=860):
    print("ready", flush=True)
    sys.stdin.read()
"""


def iio_one_shot(tmp: str) -> float:
    """Same-channel reads, the fake tree served by another process (as `percept sim` does:
    in one process the tree's server threads and the reader fight over one GIL)."""
    server = subprocess.Popen([sys.executable, "-c", TREE_SERVER, tmp], cwd=ROOT,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert server.stdout is not None and server.stdout.readline().strip() == "ready"
        adc = IioAdc("ads1015", iio_root=f"{tmp}/sys", dev_dir=f"{tmp}/dev")
        adc.open()
        try:
            adc.read("voltage0")   # the first read switches the MUX and waits
            return _rate(lambda: adc.read("voltage0"))
        finally:
            adc.close()
    finally:
        server.communicate("", timeout=10)


def iio_driver_alone(tmp: str) -> float:
    """The driver's own cost: one-shot reads of a tree of plain files (instant answers)."""
    _static_tree(tmp)
    adc = IioAdc("mcp3008", iio_root=f"{tmp}/sys/bus/iio/devices", dev_dir=f"{tmp}/dev",
                 bits=10)
    adc.open()
    try:
        return _rate(lambda: adc.read("voltage0"))
    finally:
        adc.close()


def iio_buffered(tmp: str) -> tuple[float, int]:
    with FakeIioDevice(f"{tmp}/sys", f"{tmp}/dev", _pins(), sampling_frequency=860) as fake:
        adc = IioAdc("ads1015", iio_root=f"{tmp}/sys", dev_dir=f"{tmp}/dev", trigger="t0")
        adc.open()
        try:
            adc.start_stream(("voltage0",), 860)
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < 3.0:
                n += len(adc.read_stream(0.1))
            return n / (time.perf_counter() - start), fake.dropped_scans
        finally:
            adc.close()


def ads7950_buffered(tmp: str, rate: float = 1000.0) -> tuple[float, int]:
    """Four channels scanned by the ti-ads7950 twin at ``rate``, read with read_scans."""
    pins = AnalogInputs(seed=1)
    for pin in range(4):
        pins.connect(pin, lambda t: 1.234)
    with FakeIioDevice(f"{tmp}/sys", f"{tmp}/dev", pins, template="ads7950",
                       trigger="t1k") as fake:
        adc = IioAdc("ads7950", iio_root=f"{tmp}/sys", dev_dir=f"{tmp}/dev", trigger="t1k")
        adc.open()
        try:
            adc.start_stream(("voltage0", "voltage1", "voltage2", "voltage3"), rate)
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < 3.0:
                n += len(adc.read_scans(0.1)[0])
            return n / (time.perf_counter() - start), fake.dropped_scans
        finally:
            adc.close()


def column_decoder() -> float:
    """Scans a second read_scans' decoder turns into columns, 10-scan reads (a PSD cycle)."""
    layout = ScanLayout([*((f"voltage{i}", i, parse_scan_type("le:u12/16>>0"))
                           for i in range(4)),
                         ("timestamp", 4, parse_scan_type("le:s64/64>>0"))])
    decoder = layout.column_decoder()
    assert decoder is not None
    scans = b"".join(struct.pack("<4Hq", *(0x1000 * c + i % 4096 for c in range(4)), i)
                     for i in range(10))
    return _rate(lambda: decoder.decode(scans), 1.0) * 10


def decoder() -> float:
    layout = ScanLayout([("in_voltage0", 0, parse_scan_type("le:s16/16>>0")),
                         ("in_timestamp", 8, parse_scan_type("le:s64/64>>0"))])
    scans = b"".join(struct.pack("<h6xq", i % 30000, i) for i in range(64))
    layout.decode(scans)
    return _rate(lambda: layout.decode(scans), 1.0) * 64


# --- daemon CPU --------------------------------------------------------------------------
# Two PSD heads on one MCP3008 read through the kernel's mcp320x driver (IIO; the ADS1115's
# kernel driver waits two conversion periods per channel switch, too slow for two pulsed
# heads at 100 Hz), each with its own emitter line.
PSD_A = ('[[device]]\nname = "psd_a"\nkind = "psd"\nadc = "iio"\niio_device = "mcp3008"\n'
         'baseline_m = 0.08\nrate_hz = 100.0\nchannels = ["voltage0", "voltage1"]\n')
PSD_B = ('[[device]]\nname = "psd_b"\nkind = "psd"\nadc = "iio"\niio_device = "mcp3008"\n'
         'baseline_m = 0.08\nrate_hz = 100.0\nchannels = ["voltage2", "voltage3"]\n')


def wakeup_cost_us(period_s: float = 0.0015, window_s: float = 2.0) -> float:
    """CPU one timer wake-up costs this machine [us]: the floor under every paced driver."""
    n, cpu0, start = 0, time.process_time(), time.monotonic()
    while time.monotonic() - start < window_s:
        time.sleep(period_s)
        n += 1
    return (time.process_time() - cpu0) / n * 1e6


def _emitter(root: str, gpio: int) -> str:
    return f'emitter_gpio = "{root}/sys/class/gpio/gpio{gpio}/value"\n'


BUFFERED = ('iio_device = "ads7950"\nbuffered = true\niio_trigger = "percept-1khz"\n'
            'scan_rate_sps = 1000.0\n')


def _buffered(text: str, together: bool = True) -> str:
    """The head on an ADS7950's buffer; ``together``: both emitters in one slot (the heads
    look opposite ways and cannot see each other's spots)."""
    extra = "emitters_together = true\n" if together else ""
    return text.replace('iio_device = "mcp3008"\n', BUFFERED + extra)


def _daemon_config(path: str, root: str | None, pulsed: bool = True,
                   buffered: bool = False, together: bool = True) -> None:
    lines = [f'[bus]\nprefix = "adcbench"\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n']
    if root is not None:
        where = f'iio_root = "{root}/sys/bus/iio/devices"\niio_dev_dir = "{root}/dev"\n'
        a, b = ((_buffered(PSD_A, together), _buffered(PSD_B, together)) if buffered
                else (PSD_A, PSD_B))
        lines.append(a + where + (_emitter(root, 17) if pulsed else ""))
        lines.append(b + where + (_emitter(root, 18) if pulsed else ""))
    with open(path, "w") as f:
        f.write("".join(lines))


def _static_tree(root: str) -> None:
    """An mcp3008 IIO tree of plain files with fixed codes: a converter that answers at once
    (as polled SPI does), so the daemon's own cost shows without a twin's hand-off."""
    device = f"{root}/sys/bus/iio/devices/iio:device0"
    os.makedirs(device, exist_ok=True)
    files = {"name": "mcp3008", "in_voltage_scale": "3.222656250"}
    for channel, code in enumerate((300, 150, 280, 160)):
        files[f"in_voltage{channel}_raw"] = str(code)
    for name, text in files.items():
        with open(f"{device}/{name}", "w") as f:
            f.write(text + "\n")
    for gpio in (17, 18):
        os.makedirs(f"{root}/sys/class/gpio/gpio{gpio}", exist_ok=True)
        with open(f"{root}/sys/class/gpio/gpio{gpio}/value", "w") as f:
            f.write("0\n")


def _start_sim(tmp: str, name: str, buffered: bool) -> tuple[subprocess.Popen, str]:
    """`percept sim` serving the two heads' converter; (process, the twin's sysroot)."""
    a, b = (_buffered(PSD_A), _buffered(PSD_B)) if buffered else (PSD_A, PSD_B)
    path = f"{tmp}/{name}.toml"
    with open(path, "w") as f:
        f.write(f'[sim]\nlink_dir = "{tmp}/{name}-links"\n'
                + a + 'emitter_gpio = "/sys/class/gpio/gpio17/value"\ntwin = true\n'
                'mount = [0.05, -0.12, -90.0]\n'
                + b + 'emitter_gpio = "/sys/class/gpio/gpio18/value"\ntwin = true\n'
                'mount = [0.05, 0.12, 90.0]\n')
    sim = percept("sim", "--config", path, stdout=subprocess.PIPE, stdin=subprocess.PIPE,
                  text=True)
    assert sim.stdout is not None
    root = json.loads(sim.stdout.readline())["port"]
    json.loads(sim.stdout.readline())
    return sim, root


def daemon_cpu(tmp: str) -> dict:
    """`percept sim` serves the converter (files, FIFOs: another process); `percept run`
    reads it as /sys: buffered; one-shot pulsed and continuous; against the same daemon with
    no devices."""
    sim, root = _start_sim(tmp, "buffered", buffered=True)
    try:
        _daemon_config(f"{tmp}/buffered.toml", root, buffered=True)
        buffered_cpu, buffered_snapshot = measure_daemon(f"{tmp}/buffered.toml")
        _daemon_config(f"{tmp}/in_turn.toml", root, buffered=True, together=False)
        in_turn_cpu, _ = measure_daemon(f"{tmp}/in_turn.toml")
    finally:
        stop(sim)
    sim, root = _start_sim(tmp, "sim", buffered=False)
    try:
        busy, steady, idle = f"{tmp}/busy.toml", f"{tmp}/steady.toml", f"{tmp}/idle.toml"
        _daemon_config(busy, root)
        _daemon_config(steady, root, pulsed=False)
        _daemon_config(idle, None)
        idle_cpu, _ = measure_daemon(idle)
        busy_cpu, snapshot = measure_daemon(busy)
        steady_cpu, _ = measure_daemon(steady)
    finally:
        stop(sim)
    _static_tree(f"{tmp}/static")
    _daemon_config(f"{tmp}/static.toml", f"{tmp}/static")
    static_cpu, static_snapshot = measure_daemon(f"{tmp}/static.toml")
    return {"idle": idle_cpu, "busy": busy_cpu, "steady": steady_cpu, "static": static_cpu,
            "buffered": buffered_cpu, "buffered_devices": buffered_snapshot["devices"],
            "in_turn": in_turn_cpu,
            "devices": snapshot["devices"], "static_devices": static_snapshot["devices"]}


def main() -> None:
    tmp = tempfile.mkdtemp(prefix="percept-adc-", dir="/dev/shm" if os.path.isdir("/dev/shm")
                           else None)
    print("samples per second through each backend, against its twin")
    rows = [
        ("ADS1115 single-shot, 860 SPS, 400 kHz I2C", ads1115(1.0, 400_000, False), 860,
         "the chip's 860 SPS"),
        ("ADS1115 driver capacity (instant twin)", ads1115(0.0, 0, True), 860,
         "the chip's 860 SPS (target >= 10x)"),
        ("MCP3008 at 1 MHz SPI", mcp3008(), 41_667, "its clock: 41 667 reads/s"),
        ("IIO one-shot reads, same channel (ads1015)", iio_one_shot(f"{tmp}/one"), 860,
         "the chip's 860 SPS"),
    ]
    rows.append(("IIO driver alone, a tree of plain files", iio_driver_alone(f"{tmp}/plain"),
                 860, "the chip's 860 SPS (target >= 10x)"))
    buffered, dropped = iio_buffered(f"{tmp}/buf")
    rows.append(("IIO buffered capture at 860 SPS", buffered, 860, f"requested ({dropped} "
                 "scans dropped)"))
    rows.append(("IIO scan decoder, 64-scan reads", decoder(), 860, "the chip's 860 SPS"))
    scans, dropped = ads7950_buffered(f"{tmp}/ads7950")
    rows.append(("ADS7950 buffer, 4 channels at 1000 scans/s", scans, 1000,
                 f"requested ({dropped} dropped)"))
    rows.append(("read_scans column decoder, 10-scan reads", column_decoder(), 1000,
                 "the PSD capture's 1000 scans/s (target >= 10x)"))
    for label, rate, base, what in rows:
        print(f"{label:<44} {rate:>12,.0f} /s  {rate / base:>8.1f}x {what}")
    r = daemon_cpu(tmp)
    devices = r["devices"]
    rate = sum(d["rate_hz"] for d in devices)
    buffered_rate = sum(d["rate_hz"] for d in r["buffered_devices"])
    print("\ndaemon CPU, % of one core (the converter twin in another process)")
    print(f"{'daemon with no devices (baseline)':<48} {100 * r['idle']:>6.2f} %")
    print(f"{f'two pulsed PSDs, ADS7950 IIO buffer ({buffered_rate:.0f}/s)':<48} "
          f"{100 * r['buffered']:>6.2f} %   (target < 3 %; emitters together: 2 slots)")
    print(f"{'the same, emitters in turn (3 slots a cycle)':<48} {100 * r['in_turn']:>6.2f} %")
    print(f"{f'the same one-shot, MCP3008 via IIO sysfs ({rate:.0f}/s)':<48} "
          f"{100 * r['busy']:>6.2f} %   (each read a twin hand-off)")
    print(f"{'the same, emitters always on (continuous)':<48} {100 * r['steady']:>6.2f} %")
    static_rate = sum(d["rate_hz"] for d in r["static_devices"])
    print(f"{f'pulsed, a tree that answers at once ({static_rate:.0f}/s)':<48} "
          f"{100 * r['static']:>6.2f} %   (no twin hand-off per read)")
    print(f"{'one timer wake-up on this machine':<48} {wakeup_cost_us():>6.1f} us CPU "
          "(two heads: pulsed 1.5 a measurement, continuous 0.5)")
    every = [*r["buffered_devices"], *devices]
    bad = [d["name"] for d in every if d["state"] != "STREAMING"]
    if bad or not devices or not r["buffered_devices"]:
        print(f"WARNING: not streaming: {bad or 'no devices'}")
    for d in every:
        print(f"  {d['name']}: {d['rate_hz']} Hz, frames good {d['frames_good']}, "
              f"bad {d['frames_bad']}, overruns {d.get('overruns')}")


if __name__ == "__main__":
    main()
