"""MaxBotix MaxSonar serial ASCII output: codec with no I/O.

Wire format, all families 9600 8N1 (RS-232 polarity, or inverted TTL on LV/XL):

    LV  (MB10x0)  'R' d d d  CR        inches, 6..255   every 49 ms
    XL  (MB7xx0)  'R' d d d  CR        cm, 20..765      every 100 ms
    HRLV(MB1003)  'R' d d d d CR       mm, 300..5000    every 100 ms
    HRXL(MB7369)  'R' d d d d CR       mm, 500..9999    every 150 ms

``R`` = 0x52, CR = 0x0D. HRUSB sends a space (0x20) before CR; it is accepted. The HR series
prints a power-up banner of text lines; stray 0xFF bytes appear on real lines. The decoder
counts everything that is not a well-formed frame and resynchronises on the next ``R``.

Decisions where the reference leaves questions open (sonar.md, open questions 2 and 4):

* LV "no target" is 255 (the pulse-width output's no-target value); 254 is a valid 6.45 m.
* A reading at the model's minimum (LV 6 in, XL 20 cm, HR blanking value) is TOO_NEAR: the
  sensor clamps anything closer to that value, so it cannot tell "at" from "closer".
* HRXL is the 10 m model (no target 9999, blanking 500); HRLV the 5 m model, whose maximum
  is 5000 mm (HRUSB datasheet) while 5 m units are seen sending 4999 with no target
  (EnviroDIY): both 4999 and 5000 read as no return; the twin sends 5000.
* HR models compensate the speed of sound internally; LV and XL compute distance at a fixed
  speed implied by their vendor factor (147 us/in, 58 us/cm) and are corrected by the driver.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.sonar.sound import assumed_speed

START = 0x52  # 'R'
CR = 0x0D
SPACE = 0x20
STRAY = 0xFF
DIGITS = range(0x30, 0x3A)
INCH = 0.0254


@dataclass(frozen=True)
class MaxbotixModel:
    """What differs between MaxSonar families; everything else is shared code."""

    name: str
    digits: int
    unit: str                   # 'in', 'cm' or 'mm'
    unit_m: float               # metres per count
    min_value: int              # clamp value: readings at or below are TOO_NEAR
    no_target_value: int        # values from here to max_value mean no echo
    max_value: int              # the largest value the sensor sends
    period_s: float             # time between readings
    compensated: bool           # speed of sound compensated inside the sensor
    us_per_unit: float | None   # vendor round-trip factor when uncompensated
    field_of_view_deg: float    # default full beam angle (typical datasheet plot, unsourced)
    startup_s: float            # power-up to first reading
    banner: tuple[str, ...] = ()

    @property
    def frame_length(self) -> int:
        return self.digits + 2

    @property
    def min_range_m(self) -> float:
        return self.min_value * self.unit_m

    @property
    def max_range_m(self) -> float:
        return (self.no_target_value - 1) * self.unit_m

    @property
    def assumed_speed(self) -> float | None:
        """Speed of sound [m/s] the sensor assumes, or None when it compensates itself."""
        if self.compensated or self.us_per_unit is None:
            return None
        return assumed_speed(self.us_per_unit, self.unit_m)

    def transmit_offset_s(self, byte_time_s: float) -> float:
        """Seconds from the start of a ranging cycle to the first byte of its frame.

        LV: the frame is sent in the last 4.7 ms of the 49 ms cycle. The other families
        are modelled the same way: the frame ends as the next cycle starts.
        """
        if self.name == "LV":
            return self.period_s - 0.0047
        return max(0.0, self.period_s - self.frame_length * byte_time_s)

    def latency_s(self, byte_time_s: float) -> float:
        """Seconds from the acoustic burst to the frame's final byte arriving."""
        return self.transmit_offset_s(byte_time_s) + self.frame_length * byte_time_s


HR_BANNER = ("HRXL-MaxSonar-WRL", "PN:MB7386", "Copyright 2011-2013", "MaxBotix Inc.",
             "RoHS 1.8b090 0713", "TempI")

MODELS: dict[str, MaxbotixModel] = {
    "LV": MaxbotixModel("LV", 3, "in", INCH, 6, 255, 255, 0.049, False, 147.0, 40.0, 0.350),
    "XL": MaxbotixModel("XL", 3, "cm", 0.01, 20, 765, 765, 0.100, False, 58.0, 30.0, 0.350),
    "HRLV": MaxbotixModel("HRLV", 4, "mm", 0.001, 300, 4999, 5000, 0.100, True, None, 30.0, 0.300,
                          HR_BANNER),
    "HRXL": MaxbotixModel("HRXL", 4, "mm", 0.001, 500, 9999, 9999, 0.150, True, None, 20.0, 0.300,
                          HR_BANNER),
}


@dataclass(frozen=True)
class MaxbotixFrame:
    """One well-formed frame: the number the sensor sent, in its model's unit."""

    value: int


def encode(model: MaxbotixModel, value: int) -> bytes:
    """Frame bytes for ``value`` (clamped to what the digits can carry)."""
    value = max(0, min(value, 10**model.digits - 1))
    return b"R" + f"{value:0{model.digits}d}".encode("ascii") + b"\r"


@dataclass
class DecoderStats:
    """Counters of what the decoder saw; never reset by the decoder."""

    frames: int = 0
    bad_frames: int = 0     # a frame started (R + digit) but broke: lost CR, wrong length
    junk_bytes: int = 0     # bytes outside any frame: 0xFF, banner text, noise


@dataclass
class MaxbotixDecoder:
    """Bytes in, frames out. ``feed`` never raises; malformed input is counted and skipped."""

    model: MaxbotixModel
    stats: DecoderStats = field(default_factory=DecoderStats)
    _digits: bytearray = field(default_factory=bytearray)
    _in_frame: bool = False
    _space_seen: bool = False

    def reset(self) -> None:
        """Forget a partial frame (after a timeout or reconnect); it is counted as bad."""
        if self._in_frame:
            self._abandon()

    def bytes_needed(self) -> int:
        """The fewest bytes that could complete the next frame (a read threshold)."""
        if not self._in_frame:
            return self.model.frame_length
        return self.model.digits - len(self._digits) + 1

    def feed(self, data: bytes) -> list[MaxbotixFrame]:
        return [frame for frame, _ in self.feed_with_offsets(data)]

    def feed_with_offsets(self, data: bytes) -> list[tuple[MaxbotixFrame, int]]:
        """Frames completed by ``data``, each with the offset just past its CR in ``data``."""
        frames: list[tuple[MaxbotixFrame, int]] = []
        for index, byte in enumerate(data):
            frame = self._step(byte)
            if frame is not None:
                frames.append((frame, index + 1))
        return frames

    def _restart(self, in_frame: bool) -> None:
        self._digits.clear()
        self._in_frame = in_frame
        self._space_seen = False

    def _abandon(self) -> None:
        """Count the partial frame: bad if digits arrived, else just a junk 'R'."""
        if self._digits:
            self.stats.bad_frames += 1
        else:
            self.stats.junk_bytes += 1
        self._restart(False)

    def _step(self, byte: int) -> MaxbotixFrame | None:
        if not self._in_frame:
            if byte == START:
                self._restart(True)
            else:
                self.stats.junk_bytes += 1
            return None
        if byte in DIGITS and not self._space_seen and len(self._digits) < self.model.digits:
            self._digits.append(byte)
            return None
        if byte == CR and len(self._digits) == self.model.digits:
            value = int(self._digits.decode("ascii"))
            self._restart(False)
            self.stats.frames += 1
            return MaxbotixFrame(value)
        if byte == SPACE and len(self._digits) == self.model.digits and not self._space_seen:
            self._space_seen = True
            return None
        if byte == STRAY:
            self.stats.junk_bytes += 1   # the sensor injects these anywhere: drop, carry on
            return None
        # Anything else breaks the frame: too many digits, lost CR, noise inside.
        self._abandon()
        if byte == START:
            self._restart(True)
        else:
            self.stats.junk_bytes += 1
        return None
