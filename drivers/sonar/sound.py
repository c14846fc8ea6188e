"""Speed of sound and time-of-flight conversion.

c(T) = 331.3 * sqrt(1 + T / 273.15) m/s for dry air at T degrees Celsius (sonar.md section 4);
a round trip of t seconds is a distance of c * t / 2 metres.

Sensors that report a distance compute it with a fixed speed of sound of their own; such a
distance is rescaled by c(T) / c_assumed. Sensors that compensate internally (MaxBotix HR
series) are left alone.
"""

from __future__ import annotations

import math

KELVIN_OFFSET = 273.15
C_AT_0C = 331.3  # m/s


def speed_of_sound(temperature_c: float) -> float:
    """Speed of sound in dry air [m/s] at ``temperature_c`` [degrees C]."""
    if temperature_c <= -KELVIN_OFFSET:
        raise ValueError(f"temperature below absolute zero: {temperature_c} C")
    return C_AT_0C * math.sqrt(1.0 + temperature_c / KELVIN_OFFSET)


def distance_from_round_trip(round_trip_s: float, temperature_c: float) -> float:
    """Distance [m] to the reflector for an echo arriving ``round_trip_s`` after the burst."""
    return speed_of_sound(temperature_c) * round_trip_s / 2.0


def round_trip_from_distance(distance_m: float, temperature_c: float) -> float:
    """Echo delay [s] for a reflector at ``distance_m``."""
    return 2.0 * distance_m / speed_of_sound(temperature_c)


def assumed_speed(us_per_unit: float, unit_m: float) -> float:
    """The speed of sound [m/s] implied by a vendor factor of ``us_per_unit`` round-trip
    microseconds per distance unit of ``unit_m`` metres (MaxBotix 147 us/in -> 345.6 m/s)."""
    return 2.0 * unit_m / (us_per_unit * 1e-6)


def compensate(distance_m: float, assumed_c: float, temperature_c: float) -> float:
    """Correct a distance computed by a sensor at ``assumed_c`` for the actual air temperature."""
    return distance_m * speed_of_sound(temperature_c) / assumed_c
