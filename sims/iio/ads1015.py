"""Template ``"ads1015"``: ti-ads1015.c with the ADS1115 channel specs, as the kernel registers it.

``name`` reads "ads1015" for both parts. Channels [scan index]: voltage0-voltage1 [0],
voltage0-voltage3 [1], voltage1-voltage3 [2], voltage2-voltage3 [3], voltage0..voltage3
[4..7], timestamp [8]. Per channel ``_raw``, ``_scale`` (IIO_VAL_FRACTIONAL_LOG2: full-scale
mV / 2**15 printed "%d.%09u", "0.062500000" at +-2.048 V) and ``_sampling_frequency``
("128"). The driver's ``scale_available`` and ``sampling_frequency_available`` are device
attributes (IIO_CONST_ATTR_NAMED), not ``in_voltage_*_available``. Scan type ``le:s16/16>>0``
(ADS1015_V_CHAN(..., 16, 0): sign 's', realbits 16, storagebits 16, shift 0, IIO_CPU, which
reads "le" on a little-endian host and "be" on a big-endian one), timestamp ``le:s64/64>>0``.
Codes: two's complement of the input over the channel's PGA full scale, clipped to
-0x8000..0x7FFF. Written ``_scale`` and ``_sampling_frequency`` values must be ones the
driver lists (else EINVAL on a kernel).

One-shot reads (``ads1015_read_raw`` / ``ads1015_get_adc_result``): one chip, one MUX, one
mutex (a lock here: readers of different channels wait for each other), and direct mode
claimed (EBUSY while a capture runs). The chip converts continuously while in use. A read
whose channel configuration (MUX, PGA, DR) differs from the one in the config register, the
first read after probe, and the first read after the runtime-PM autosuspend (2 s without a
read or a capture: single-shot mode, so the result is invalid on resume) reprogram the chip
and sleep ``conv_time`` = ``ceil(1e6 / dr_old) + ceil(1e6 / dr_new)`` us plus
``conv_time // 10`` (10 % clock tolerance) -- see :func:`ads1015_conv_time_us` -- and then
return a conversion taken at the end of that wait. Any other read returns the latest
conversion at once, which the twin takes at the instant of the read: it ignores that this
conversion is up to 1/DR old (and that a delta-sigma conversion averages over its period).

Buffered capture: exactly one voltage element at a time (``iio_validate_scan_mask_onehot``),
and a trigger must be set; scans come at the channel's sampling frequency on an absolute
schedule (as if the trigger ran at the data rate), each converted and stamped at its
scheduled instant. A capture leaves the MUX on its channel.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from functools import partial

from drivers.adc.iio_scan import ScanType, format_fractional_log2
from sims.analog import AnalogInputs
from sims.iio.template import Capture, Channel, IioTemplate

ADS1115_FULL_SCALE_MV = (6144, 4096, 2048, 1024, 512, 256, 256, 256)   # PGA (DT ti,gain) 0..7
ADS1115_RATES = (8, 16, 32, 64, 128, 250, 475, 860)                     # DR 0..7 [SPS]
ADS1115_SCALE_AVAILABLE = "0.1875 0.125 0.0625 0.03125 0.015625 0.007813"
ADS1115_BITS = 16

ADS1015_SLEEP_DELAY_NS = 2_000_000_000  # ADS1015_SLEEP_DELAY_MS: runtime-PM autosuspend delay
ADS1015_RESET_MUX = 0                   # config register at reset (0x8583): MUX AIN0-AIN1,
ADS1015_RESET_PGA = 2                   # PGA +-2.048 V,
ADS1015_RESET_RATE = 128                # DR 128 SPS

ADS1015_CHANNELS = (
    Channel("voltage0-voltage1", 0, 1, 0),
    Channel("voltage0-voltage3", 0, 3, 1),
    Channel("voltage1-voltage3", 1, 3, 2),
    Channel("voltage2-voltage3", 2, 3, 3),
    *(Channel(f"voltage{pin}", pin, None, 4 + pin) for pin in range(4)),
)
ADS1015_TIMESTAMP_INDEX = 8
ADS1015_SCAN_TYPE = ScanType.cpu(True, ADS1115_BITS, 16)     # ADS1015_V_CHAN(..., 16, 0)


def ads1015_conv_time_us(old_sps: int, new_sps: int) -> int:
    """How long ti-ads1015 sleeps after reprogramming the chip [us]: one conversion at the old
    data rate, one at the new, plus 10 % for the internal clock (``ads1015_get_adc_result``:
    DIV_ROUND_UP, then ``conv_time += conv_time / 10``)."""
    conv_time = -(-1_000_000 // old_sps) + -(-1_000_000 // new_sps)
    return conv_time + conv_time // 10


class Ads1015(IioTemplate):
    """An ADS1115 behind ti-ads1015: ``sampling_frequency`` [SPS] and ``gain_index`` (0..7,
    +-6.144 .. +-0.256 V) are every channel's power-on settings."""

    driver = "ti-ads1015"
    channels = ADS1015_CHANNELS
    buffered = True
    timestamp_index = ADS1015_TIMESTAMP_INDEX
    onehot = True
    direct_mode = True
    converts_when_due = True

    def __init__(self, pins: AnalogInputs, noise_lsb: float = 0.0, seed: int = 0,
                 sampling_frequency: int = 128, gain_index: int = 2) -> None:
        super().__init__("ads1015", pins, noise_lsb, seed)
        self.sampling_frequency = sampling_frequency
        self.gain_index = gain_index

    def power_on(self, now_ns: int) -> None:
        self._pga = {ch.name: self.gain_index for ch in self.channels}
        self._rate = {ch.name: self.sampling_frequency for ch in self.channels}
        # the config register (MUX, PGA, data rate) as the chip holds it; probe sets
        # continuous mode and marks the conversion register invalid
        self._mux = (ADS1015_RESET_MUX, ADS1015_RESET_PGA, ADS1015_RESET_RATE)
        self._conv_invalid = True
        self._suspend_ns: int | None = now_ns + ADS1015_SLEEP_DELAY_NS   # None: in use

    # -- attributes -------------------------------------------------------------------------

    def files(self) -> dict[str, str]:
        files = {"scale_available": f"{ADS1115_SCALE_AVAILABLE}\n",
                 "sampling_frequency_available": f"{' '.join(map(str, ADS1115_RATES))}\n"}
        for ch in self.channels:
            files[f"in_{ch.name}_scale"] = self.scale_text(ch.name)
            files[f"in_{ch.name}_sampling_frequency"] = f"{self._rate[ch.name]}\n"
        return files

    def writable(self) -> list[tuple[str, Callable[[str], str | None]]]:
        attrs: list[tuple[str, Callable[[str], str | None]]] = []
        for ch in self.channels:
            attrs.append((f"in_{ch.name}_scale", partial(self.set_scale, ch.name)))
            attrs.append((f"in_{ch.name}_sampling_frequency", partial(self.set_rate, ch.name)))
        return attrs

    def scale_text(self, channel: str) -> str:
        full_scale = ADS1115_FULL_SCALE_MV[self._pga[channel]]
        return f"{format_fractional_log2(full_scale, ADS1115_BITS - 1)}\n"

    def set_scale(self, channel: str, text: str) -> str | None:
        try:
            full_scale = round(float(text) * 2 ** (ADS1115_BITS - 1))
        except ValueError:
            return None
        if full_scale not in ADS1115_FULL_SCALE_MV:
            return None
        self._pga[channel] = ADS1115_FULL_SCALE_MV.index(full_scale)
        return self.scale_text(channel)

    def set_rate(self, channel: str, text: str) -> str | None:
        try:
            rate = float(text)
        except ValueError:
            return None
        if rate not in ADS1115_RATES:
            return None
        self._rate[channel] = int(rate)
        return f"{int(rate)}\n"

    def scan_type(self, channel: Channel) -> ScanType:
        return ADS1015_SCAN_TYPE

    # -- the conversion ---------------------------------------------------------------------

    def lsb_v(self, channel: Channel) -> float:
        return ADS1115_FULL_SCALE_MV[self._pga[channel.name]] / 1000 / 2 ** (ADS1115_BITS - 1)

    def code_range(self) -> tuple[int, int]:
        return -0x8000, 0x7FFF

    # -- one-shot reads ---------------------------------------------------------------------

    def begin_read(self, channel: Channel, now_ns: int) -> int:
        if self._suspend_ns is not None and now_ns >= self._suspend_ns:
            self._conv_invalid = True   # runtime resume: continuous mode again
        self._suspend_ns = None         # pm_runtime_get_sync
        config = (channel.scan_index, self._pga[channel.name], self._rate[channel.name])
        old_rate = self._mux[2]
        if config != self._mux:
            self._mux = config
            self._conv_invalid = True
        if not self._conv_invalid:
            return 0
        return ads1015_conv_time_us(old_rate, config[2]) * 1000

    def end_read(self) -> None:
        self._conv_invalid = False

    def idle(self, now_ns: int) -> None:
        self._suspend_ns = now_ns + ADS1015_SLEEP_DELAY_NS     # pm_runtime_put_autosuspend

    # -- buffered capture -------------------------------------------------------------------

    def capture_rate(self, channel: Channel) -> float:
        return float(self._rate[channel.name])

    def capture_started(self, channels: tuple[Channel, ...]) -> None:
        # preenable powers the chip; the trigger handler programs the MUX for this channel
        channel = channels[0]
        self._suspend_ns = None
        self._mux = (channel.scan_index, self._pga[channel.name], self._rate[channel.name])
        self._conv_invalid = False

    def capture_stopped(self, now_ns: int) -> None:
        self._suspend_ns = now_ns + ADS1015_SLEEP_DELAY_NS     # postdisable: power off

    def due_scans(self, capture: Capture, now_ns: int, offset_ns: int,
                  manual: bool) -> Iterator[bytes]:
        """Every scan due by ``now_ns`` on the absolute schedule, each converted and stamped
        at its own instant."""
        while capture.next_ns <= now_ns:
            due = capture.next_ns
            scan = capture.pack((self.convert(capture.channel, due),), due + offset_ns)
            capture.k += 1
            capture.next_ns = capture.due_ns(capture.k)
            yield scan
