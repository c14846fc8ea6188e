"""PSD arithmetic, triangulation and the background rejection of the pulsed scheme."""

import math

import pytest

from drivers.psd.position import DarkCurrent, Triangulation, quality, spot_position
from drivers.psd.psd_session import PsdSensor, PsdStatus, interpret
from drivers.reading import RangeStatus
from sims.psd_physics import PsdHead
from sims.world import Pose2D, World

GEOMETRY = Triangulation(baseline_m=0.08, focal_length_m=0.025, psd_offset_m=0.0033)
L = 0.006


NO_DARK = DarkCurrent()


def sensor(geometry=GEOMETRY, dark=NO_DARK):
    return PsdSensor("psd", "voltage0", "voltage1", L, 470e3, dark, min_signal_a=20e-9,
                     good_signal_a=1e-6, geometry=geometry)


@pytest.mark.parametrize(("i1", "i2", "x"), [
    (1.0, 1.0, 0.0),                 # centred spot
    (0.0, 1.0, L / 2),               # all current at electrode 2: at its end
    (1.0, 0.0, -L / 2),
    (3e-6, 1e-6, -L / 4),            # (L/2)(1-3)/4
    (2.5e-7, 7.5e-7, L / 4),
])
def test_position_formula_against_known_currents(i1, i2, x):
    assert spot_position(i1, i2, L) == pytest.approx(x, abs=1e-15)


def test_position_is_independent_of_intensity():
    assert spot_position(1e-6, 3e-6, L) == pytest.approx(spot_position(1e-9, 3e-9, L))


def test_no_current_gives_no_position():
    assert math.isnan(spot_position(0.0, 0.0, L))
    assert math.isnan(spot_position(-1e-9, 0.5e-9, L))


def test_triangulation_round_trip_and_limits():
    for d in (0.4, 1.0, 2.0, 4.0):
        assert GEOMETRY.distance(GEOMETRY.position(d)) == pytest.approx(d)
    near, far = GEOMETRY.limits(L)
    assert near == pytest.approx(0.002 / (0.0033 + 0.95 * 0.003))
    assert far == pytest.approx(0.002 / (0.0033 - 0.95 * 0.003))
    # the chapter's square law: 1 um of position is 2 mm of range at 2 m
    assert GEOMETRY.resolution(2.0, 1e-6) == pytest.approx(2e-3)
    assert GEOMETRY.distance(-0.004) == math.inf


def test_dark_current_doubles_per_doubling_interval():
    dark = DarkCurrent(1e-9, 2e-9, reference_c=25.0, doubling_c=6.0)
    assert dark.at(25.0) == (1e-9, 2e-9)
    assert dark.at(31.0) == pytest.approx((2e-9, 4e-9))


def test_quality_ramps_between_thresholds():
    assert quality(10e-9, 20e-9, 1e-6) == 0.0
    assert quality(1e-6, 20e-9, 1e-6) == 1.0
    assert 0.4 < quality(0.5e-6, 20e-9, 1e-6) < 0.6


def test_interpret_statuses():
    s = sensor()
    good = interpret(s, 1e-6, 1e-6, 0.0, False, True, 25.0, 0, 0)
    assert good.status is PsdStatus.OK and good.range_status is RangeStatus.GOOD
    assert good.range_m == pytest.approx(GEOMETRY.distance(0.0))
    weak = interpret(s, 5e-9, 5e-9, 0.0, False, True, 25.0, 0, 0)
    assert weak.status is PsdStatus.NO_SPOT and weak.range_m == math.inf
    clipped = interpret(s, 1e-6, 1e-6, 0.0, True, True, 25.0, 0, 0)
    assert clipped.status is PsdStatus.SATURATED and math.isnan(clipped.range_m)
    assert math.isnan(clipped.position_m), "a clipped sample must not become a position"
    edge = interpret(s, 0.0, 2e-6, 0.0, False, True, 25.0, 0, 0)
    assert edge.status is PsdStatus.OFF_DEVICE and edge.range_m == -math.inf
    no_geometry = interpret(sensor(geometry=None), 1e-6, 1e-6, 0.0, False, True, 25.0, 0, 0)
    assert math.isnan(no_geometry.range_m) and no_geometry.range_status is None


def _wall_at(distance_m):
    return World([[distance_m, -5.0, distance_m, 5.0]])


_instant = [0]


def _measure(head, pulsed, r=470e3):
    """Noisy electrode volts the way the session combines them (no ADC quantisation); each
    pair at an instant of its own (the head answers one instant with one emitter state)."""
    _instant[0] += 2
    on_ns, off_ns = _instant[0], _instant[0] + 1
    if pulsed:
        head.emitter_on = lambda: True
        on = (head.electrode_volts(1, on_ns), head.electrode_volts(2, on_ns))
        head.emitter_on = lambda: False
        off = (head.electrode_volts(1, off_ns), head.electrode_volts(2, off_ns))
        return (on[0] - off[0]) / r, (on[1] - off[1]) / r
    head.emitter_on = lambda: True
    return head.electrode_volts(1, on_ns) / r, head.electrode_volts(2, on_ns) / r


def test_pulsed_scheme_cancels_strong_ambient_light():
    # ambient light 20 times the signal: sunlight through a window
    head = PsdHead(_wall_at(2.0), Pose2D(), GEOMETRY, length_m=L, ambient_a=20e-6,
                   dark=DarkCurrent(2e-9, 3e-9), seed=3)
    truth = GEOMETRY.position(2.0)
    i1, i2 = _measure(head, pulsed=True)
    pulsed = interpret(sensor(), i1, i2, 0.0, False, True, 25.0, 0, 0)
    assert pulsed.position_m == pytest.approx(truth, abs=L * 2e-3)
    assert pulsed.range_m == pytest.approx(2.0, rel=0.02)
    i1, i2 = _measure(head, pulsed=False)
    continuous = interpret(sensor(dark=DarkCurrent(2e-9, 3e-9)), i1, i2, 0.0, False, False,
                           25.0, 0, 0)
    # without the pulsed scheme the ambient light pulls the centroid far toward the centre
    assert abs(continuous.position_m) < abs(truth) / 5
    assert abs(continuous.range_m - 2.0) > 1.0


def test_accuracy_is_about_one_part_in_ten_thousand_at_good_signal():
    head = PsdHead(_wall_at(1.0), Pose2D(), GEOMETRY, length_m=L, seed=5)
    truth = GEOMETRY.position(1.0)
    errors = []
    for _ in range(400):
        i1, i2 = _measure(head, pulsed=True)
        errors.append(spot_position(i1, i2, L) - truth)
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    assert rms < 2e-4 * L            # 1:10^4 of the length, with margin
    assert rms > 1e-6 * L            # and the noise is really there


def test_spot_partly_off_the_device_shifts_the_centroid():
    d = 0.002 / 0.0062   # images 0.1 mm inside the end of electrode 2; a 0.4 mm spot overhangs it
    head = PsdHead(_wall_at(d), Pose2D(), GEOMETRY, length_m=L, spot_width_m=0.0004)
    signal, centroid = head.signal(0)
    true_centre = GEOMETRY.position(d)
    assert true_centre == pytest.approx(L / 2 - 0.0001)
    assert centroid == pytest.approx(L / 2 - 0.00015)     # pulled inward by the lost part
    assert signal == pytest.approx(4e-6 / d ** 2 * 0.75)  # a quarter of the spot is lost
