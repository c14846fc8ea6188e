"""Analog video standards and the sampling schemes that digitise them. No I/O.

Times in seconds, rates in hertz, counts in lines / samples. 0H is the falling edge of the line
sync; a line is ``hsync | back porch | active picture | front porch``::

    0H        4.7 us          10.5 us                                62.5 us   64 us
    |  sync   | back porch    |        active picture 52 us           | f.p.  |

625/50 (PAL / CCIR, ITU-R BT.470): 625 lines, 2 fields of 312.5 lines, field 20 ms, line 64 us,
line blanking 12 us (nominal; tolerance +-0.3 us), so the active line is **52 us**. Two figures
of the chapter are wrong and are NOT used: "51.7 us active / 12.3 us retrace" is the tolerance
extreme, not the nominal 52 / 12; "14.8 MHz / 956 pixels" for square pixels is a rounding and a
typo: square-pixel 625/50 samples at **14.75 MHz**, 14.75 MHz x 64 us = **944** samples per
line, **768** active (956 would need 14.9375 MHz).

Decisions (percept design, issue 5): front porch **1.5 us** (the sources give 1.5-1.65),
back porch 5.8 us, so the active picture starts ``hsync + back porch = 10.5 us`` after 0H.
288 active lines per field (the standard's 287.5, 23.5-310 and 336-623.5, handled as field 1
lines 23-310 and field 2 lines 336-623: line 23 is frame row 0, its first half blanking), 576
per frame; frame row ``r`` is line ``r // 2`` of the top field (r even) or the bottom field
(r odd). PAL: the top field is the older one. 525/60 (EIA / NTSC M): 525 lines, 59.94
fields/s, line 63.556 us, sync 4.7 us, front porch 1.5 us, back porch 4.7 us, active
52.6555 us, 240 lines per field, bottom field first.

Sampling: BT.601 at 13.5 MHz for both standards (864 / 858 samples per line, 720 active);
square pixels at 14.75 MHz (PAL: 944 / 768) and 12 272 727 Hz = 135/11 MHz (NTSC: 780 / 640).
The active samples are centred on the analog active window: sample 0 is taken
``first_sample_s = active_start_s - (active_samples / clock_hz - active_s) / 2`` after 0H and
sample ``k`` at ``first_sample_s + k / clock_hz``. 720 BT.601 samples span 53.33 us, so 52 us of
picture are **702** samples, 9 samples of blanking each side (:func:`active_window`).

Pixel aspect as V4L2 gives it (``v4l2_cropcap.pixelaspect``): **y / x**, the height of a pixel
over its width = square-pixel clock / sampling clock inverted: 54/59 for BT.601 PAL (a BT.601
sample is 59/54 times as wide as tall), 11/10 for BT.601 NTSC, 1/1 for square sampling. The
MP4 ``pasp`` 59:54 is the inverse (x / y); H.264's 12:11 assumes 704 samples = 4:3 and differs
from 59/54 by 0.16 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from drivers.video.source import STD_NTSC_M, STD_PAL


@dataclass(frozen=True)
class VideoStandard:
    """Timing of one analog standard [s, counts]. ``first_active_line`` = the first active line
    of field 1 and of field 2 (1-based, as the standard numbers them)."""

    name: str
    lines: int
    fields_per_s: float
    line_s: float
    hsync_s: float
    front_porch_s: float
    back_porch_s: float
    active_s: float
    active_lines_per_field: int
    first_active_line: tuple[int, int]
    field_lines: float
    top_field_first: bool
    v4l2_std_id: int
    equalising_s: float
    broad_s: float

    @property
    def frame_s(self) -> float:
        return 2.0 / self.fields_per_s

    @property
    def field_s(self) -> float:
        return 1.0 / self.fields_per_s

    @property
    def active_start_s(self) -> float:
        """Start of the active picture after 0H: sync + back porch (10.5 us for PAL)."""
        return self.hsync_s + self.back_porch_s

    @property
    def blanking_s(self) -> float:
        """Line blanking: everything but the active picture (12 us for PAL)."""
        return self.line_s - self.active_s

    @property
    def active_lines_per_frame(self) -> int:
        return 2 * self.active_lines_per_field


PAL = VideoStandard(
    name="PAL", lines=625, fields_per_s=50.0, line_s=64e-6, hsync_s=4.7e-6,
    front_porch_s=1.5e-6, back_porch_s=5.8e-6, active_s=52e-6, active_lines_per_field=288,
    first_active_line=(23, 336), field_lines=312.5, top_field_first=True,
    v4l2_std_id=STD_PAL, equalising_s=2.35e-6, broad_s=27.3e-6,
)

_NTSC_LINE_S = 1001.0 / 15_750_000.0   # 63.5556 us: 15 734.26 Hz = 4.5 MHz / 286
NTSC = VideoStandard(
    name="NTSC", lines=525, fields_per_s=60000.0 / 1001.0, line_s=_NTSC_LINE_S, hsync_s=4.7e-6,
    front_porch_s=1.5e-6, back_porch_s=4.7e-6, active_s=_NTSC_LINE_S - 10.9e-6,
    active_lines_per_field=240, first_active_line=(23, 286), field_lines=262.5,
    top_field_first=False, v4l2_std_id=STD_NTSC_M,
    # [not from the reference] EIA/SMPTE 170M: equalising 2.3 us, serration 4.7 us
    equalising_s=2.3e-6, broad_s=_NTSC_LINE_S / 2 - 4.7e-6,
)


@dataclass(frozen=True)
class SamplingScheme:
    """How a grabber digitises a line of one standard: clock [Hz], samples per whole line and
    per active line, and the time after 0H [s] of active sample 0."""

    name: str            # "bt601" or "square"
    clock_hz: float
    total_samples: int
    active_samples: int
    first_sample_s: float

    @property
    def sample_s(self) -> float:
        return 1.0 / self.clock_hz

    def sample_time(self, k: float) -> float:
        """Time after 0H [s] of active sample ``k`` (fractional ``k`` allowed)."""
        return self.first_sample_s + k / self.clock_hz


BT601_NAME = "bt601"
SQUARE_NAME = "square"


def _scheme(standard: VideoStandard, name: str, clock_hz: float, total: int,
            active: int) -> SamplingScheme:
    first = standard.active_start_s - (active / clock_hz - standard.active_s) / 2.0
    return SamplingScheme(name, clock_hz, total, active, first)


_SCHEMES: dict[tuple[str, str], SamplingScheme] = {
    (PAL.name, BT601_NAME): _scheme(PAL, BT601_NAME, 13.5e6, 864, 720),
    (PAL.name, SQUARE_NAME): _scheme(PAL, SQUARE_NAME, 14.75e6, 944, 768),
    (NTSC.name, BT601_NAME): _scheme(NTSC, BT601_NAME, 13.5e6, 858, 720),
    (NTSC.name, SQUARE_NAME): _scheme(NTSC, SQUARE_NAME, 135e6 / 11.0, 780, 640),
}

# The PAL schemes; pass either to scheme_for() with another standard to get its sibling.
BT601 = _SCHEMES[(PAL.name, BT601_NAME)]
SQUARE = _SCHEMES[(PAL.name, SQUARE_NAME)]

# The exact clock ratios behind pixel_aspect (floats would give 54/59 only approximately).
_SQUARE_CLOCK = {PAL.name: Fraction(14_750_000), NTSC.name: Fraction(135_000_000, 11)}
_CLOCK = {BT601_NAME: {PAL.name: Fraction(13_500_000), NTSC.name: Fraction(13_500_000)},
          SQUARE_NAME: _SQUARE_CLOCK}


def scheme_for(standard: VideoStandard, name: str | SamplingScheme) -> SamplingScheme:
    """The sampling scheme ``name`` ("bt601" / "square", or a scheme whose name is used) of
    ``standard``."""
    key = name.name if isinstance(name, SamplingScheme) else name
    try:
        return _SCHEMES[(standard.name, key)]
    except KeyError:
        raise ValueError(f"no sampling scheme {key!r} for {standard.name}") from None


def pixel_aspect(standard: VideoStandard, scheme: str | SamplingScheme) -> Fraction:
    """V4L2 ``pixelaspect`` (y / x) of ``scheme`` on ``standard``: the sampling clock over the
    square-pixel clock. 54/59 BT.601 PAL, 11/10 BT.601 NTSC, 1 square."""
    key = scheme.name if isinstance(scheme, SamplingScheme) else scheme
    scheme_for(standard, key)   # validates
    return _CLOCK[key][standard.name] / _SQUARE_CLOCK[standard.name]


def active_window(standard: VideoStandard, scheme: str | SamplingScheme) -> tuple[float, float]:
    """The analog active picture within the digitised line, in sample coordinates.

    Returns ``(first, width)``: the picture starts at sample coordinate ``first`` (the instant
    of sample ``k`` is ``first_sample_s + k / clock_hz``; fractional coordinates interpolate)
    and lasts ``width = active_s * clock_hz`` samples, so it ends at ``first + width`` and its
    centre is ``first + width / 2``. BT.601 PAL: (9.0, 702.0), centre 360.0; square PAL:
    (0.5, 767.0), centre 384.0. NTSC square: the 52.66 us picture (646.2 samples) is wider than
    the 640 active samples, so ``first`` is negative (-3.1).
    """
    s = scheme_for(standard, scheme)
    first = (standard.active_start_s - s.first_sample_s) * s.clock_hz
    width = standard.active_s * s.clock_hz
    return round(first, 9), round(width, 9)
