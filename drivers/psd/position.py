"""The 1-D PSD's arithmetic: spot position from two electrode currents, and the distance a
triangulation geometry makes of it. No I/O.

Position (Hamamatsu, formula 3-1; chapter 8.5.4), origin at the electrical centre, electrode
1 at ``-L/2`` and electrode 2 at ``+L/2``::

    x = (L/2) * (I2 - I1) / (I1 + I2)

It is the centroid of the light spot, independent of the spot's size and intensity. Dark
current and background light add to both electrodes and pull ``x`` toward the centre; they are
removed by subtracting calibrated dark currents, or, with a pulsed emitter, by subtracting the
emitter-off pair from the emitter-on pair (synchronous detection), which cancels dark current
and ambient light together.

Triangulation (chapter 8.6.2, figure 8.10): the emitter's beam runs along the sensor's axis; a
lens of focal length ``f`` sits ``b`` (the baseline) to the side with its optical axis parallel
to the beam. A spot at distance ``d`` images ``u = f b / d`` off the lens axis; the PSD's centre
sits ``u0`` (``psd_offset``) off the axis, so ``x = u - u0`` and::

    d = f b / (x + u0)

Far objects image near ``u = 0``, near ones far out; the PSD covers ``u0 - L/2 .. u0 + L/2``.
Range resolution falls with the square of distance: ``dd = d^2 / (f b) * dx``.

Units: metres, amperes, degrees Celsius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EDGE_FRACTION = 0.95   # |x| beyond this fraction of L/2: the spot is partly off the device


@dataclass(frozen=True)
class DarkCurrent:
    """Each electrode's dark current at a reference temperature; silicon's dark current
    roughly doubles every ``doubling_c`` degrees (Hamamatsu quotes 1.1-1.15x per degree for
    PSDs, i.e. a doubling in 5-7 degrees; the default 6 is a decision, calibrate per unit)."""

    electrode1_a: float = 0.0
    electrode2_a: float = 0.0
    reference_c: float = 25.0
    doubling_c: float = 6.0

    def at(self, temperature_c: float) -> tuple[float, float]:
        factor = 2.0 ** ((temperature_c - self.reference_c) / self.doubling_c)
        return self.electrode1_a * factor, self.electrode2_a * factor


@dataclass(frozen=True)
class Triangulation:
    """Emitter-lens geometry: baseline ``b``, focal length ``f``, PSD centre offset ``u0`` [m]."""

    baseline_m: float
    focal_length_m: float
    psd_offset_m: float

    def distance(self, position_m: float) -> float:
        """Distance along the beam [m] for a spot at ``position_m``; +inf if it images at or
        beyond the lens axis (an object at infinity)."""
        u = position_m + self.psd_offset_m
        if u <= 0:
            return math.inf
        return self.focal_length_m * self.baseline_m / u

    def position(self, distance_m: float) -> float:
        """Where a spot at ``distance_m`` lands on the PSD [m, from its centre]."""
        return self.focal_length_m * self.baseline_m / distance_m - self.psd_offset_m

    def limits(self, length_m: float) -> tuple[float, float]:
        """(nearest, farthest) distance [m] whose spot lies inside the usable PSD area."""
        half = EDGE_FRACTION * length_m / 2
        near = self.distance(half)
        far = self.distance(-half)
        return near, far

    def resolution(self, distance_m: float, position_sigma_m: float) -> float:
        """Range standard deviation [m] for a position standard deviation."""
        return distance_m ** 2 / (self.focal_length_m * self.baseline_m) * position_sigma_m


def spot_position(i1_a: float, i2_a: float, length_m: float) -> float:
    """Centroid of the spot [m from the centre], NaN when the total current is not positive."""
    total = i1_a + i2_a
    if total <= 0:
        return math.nan
    return length_m / 2 * (i2_a - i1_a) / total


def quality(total_a: float, min_signal_a: float, good_signal_a: float) -> float:
    """0 at or below ``min_signal_a`` (no usable spot), rising linearly to 1 at
    ``good_signal_a``. Position noise is ``L * dI / I0`` (Hamamatsu formula 5-2), so the total
    photocurrent ``I0`` is what a position's worth depends on."""
    if total_a <= min_signal_a:
        return 0.0
    if total_a >= good_signal_a:
        return 1.0
    return (total_a - min_signal_a) / (good_signal_a - min_signal_a)
