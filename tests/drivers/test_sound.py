"""Speed of sound against the table in sonar.md section 4."""

from __future__ import annotations

import pytest

from drivers.sonar.sound import assumed_speed, compensate, distance_from_round_trip, speed_of_sound


@pytest.mark.parametrize(("celsius", "speed"), [
    (-10, 325.18), (0, 331.30), (20, 343.21), (25, 346.13), (40, 354.73)])
def test_speed_of_sound_table(celsius, speed):
    assert speed_of_sound(celsius) == pytest.approx(speed, abs=0.01)


def test_vendor_factors_imply_fixed_speeds():
    assert assumed_speed(147.0, 0.0254) == pytest.approx(345.6, abs=0.05)   # MaxBotix
    assert assumed_speed(58.0, 0.01) == pytest.approx(344.8, abs=0.05)      # 58 us/cm
    assert assumed_speed(57.0, 0.01) == pytest.approx(350.9, abs=0.05)      # NewPing


def test_round_trip_and_compensation():
    assert distance_from_round_trip(0.01, 20.0) == pytest.approx(1.716, abs=0.001)
    assert compensate(1.0, 343.21, 20.0) == pytest.approx(1.0, abs=1e-4)
    with pytest.raises(ValueError):
        speed_of_sound(-300.0)
