"""Sharp GP2Y0A curves, the fold-back latch and the update detector."""

import math
import random

import pytest

from drivers.psd.sharp import (
    GP2Y0A02,
    GP2Y0A21,
    MODELS,
    FoldbackLatch,
    SharpCurve,
    UpdateDetector,
    model_voltage,
)
from drivers.reading import RangeStatus
from sims.psd_physics import SharpRanger
from sims.world import Pose2D, ScriptedPath, World


@pytest.mark.parametrize("model", list(MODELS.values()), ids=list(MODELS))
def test_curve_round_trip_within_the_sensors_accuracy(model):
    curve = SharpCurve(model.curve)
    for d_cm in range(round(model.min_range_m * 100), round(model.max_range_m * 100) + 1):
        d = d_cm / 100
        assert curve.distance(curve.volts(d)) == pytest.approx(d, rel=1e-9)
    # table points are exact
    for d, v in model.curve:
        assert curve.volts(d) == pytest.approx(v)
    # 1.5 % of output noise is a few % of range: the round trip of a noisy output stays there
    rng = random.Random(1)
    for d in (model.min_range_m * 1.2, (model.min_range_m + model.max_range_m) / 2):
        errors = [curve.distance(curve.volts(d) * (1 + rng.gauss(0, model.noise_rel))) / d - 1
                  for _ in range(500)]
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        assert 0.005 < rms < 0.04


@pytest.mark.parametrize("model", [GP2Y0A21, GP2Y0A02], ids=["A21", "A02"])
def test_curve_agrees_with_the_published_power_law_fit(model):
    curve = SharpCurve(model.curve)
    for d, _v in model.curve:
        if d >= model.min_range_m:
            fit_cm = model.fit_a_cm * curve.volts(d) ** -model.fit_b
            assert fit_cm / 100 == pytest.approx(d, rel=0.2)


def test_curve_refuses_a_non_monotonic_table():
    with pytest.raises(ValueError, match="fall strictly"):
        SharpCurve(((0.1, 2.0), (0.2, 2.5)))


def test_model_voltage_folds_back_below_the_peak():
    curve = SharpCurve(GP2Y0A21.curve)
    peak = model_voltage(GP2Y0A21, curve, GP2Y0A21.peak_m)
    assert peak == pytest.approx(GP2Y0A21.peak_v)
    assert model_voltage(GP2Y0A21, curve, 0.04) < peak
    assert model_voltage(GP2Y0A21, curve, 0.09) < peak
    # a close object gives the same voltage as a far one: the ambiguity
    v = model_voltage(GP2Y0A21, curve, 0.03)
    assert 0.10 < curve.distance(v) < 0.80


def test_latch_reports_too_near_through_the_fold_back():
    curve = SharpCurve(GP2Y0A21.curve)
    latch = FoldbackLatch(GP2Y0A21, curve)
    approach = [0.30, 0.20, 0.14, 0.11, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04]
    statuses = [latch.interpret(model_voltage(GP2Y0A21, curve, d)).status for d in approach]
    assert statuses[:4] == [RangeStatus.GOOD] * 4
    assert statuses[4:] == [RangeStatus.TOO_NEAR] * 6   # fold-back detected, not "far"
    # backing away again: TOO_NEAR a little longer (the safe side), then good ranges
    recede = [0.06, 0.08, 0.10, 0.13, 0.17, 0.25]
    out = [latch.interpret(model_voltage(GP2Y0A21, curve, d)) for d in recede]
    assert [o.status for o in out[:4]] == [RangeStatus.TOO_NEAR] * 4
    assert out[-1].status is RangeStatus.GOOD and out[-1].range_m == pytest.approx(0.25)


def test_latch_edges():
    curve = SharpCurve(GP2Y0A21.curve)
    latch = FoldbackLatch(GP2Y0A21, curve)
    assert latch.interpret(0.2).status is RangeStatus.NO_RETURN   # below the 80 cm voltage
    assert latch.interpret(0.2).range_m == math.inf
    assert latch.interpret(4.5).status is RangeStatus.INVALID     # no sensor gives this
    assert latch.interpret(0.0).status is RangeStatus.INVALID
    assert latch.interpret(0.05).status is RangeStatus.INVALID    # floating line, not "far"


def _room_with_moving_robot():
    # the robot drives toward and away from a wall 1 m ahead, 0.6 m of travel
    path = ScriptedPath([(0.0, 0.0), (0.5, 0.0)], speed_m_s=0.25, yaw_rate_rad_s=1.0)
    return World([[1.0, -3, 1.0, 3]], path=path)


@pytest.mark.parametrize("period_s", [None, 0.0287, 0.0479], ids=["unit", "fast", "slow"])
@pytest.mark.parametrize("sample_ns", [4_000_000, 10_000_000], ids=["250SPS", "100SPS"])
def test_detector_yields_one_reading_per_sensor_update(period_s, sample_ns):
    world = _room_with_moving_robot()
    ranger = SharpRanger(world, Pose2D(), GP2Y0A02, start_mono_ns=0, seed=7, period_s=period_s)
    detector = UpdateDetector(GP2Y0A02.update_period_s, GP2Y0A02.update_tolerance_s, 0.004)
    updates = []
    t = 0
    while t < 3_000_000_000:
        updates.extend(detector.feed(ranger.volts(t), t))
        t += sample_ns
    # the twin's real change times after start-up
    period = ranger.period_s
    expected = int((3.0 - ranger.STARTUP_S) / period)
    assert abs(len(updates) - expected) <= 2
    assert detector.detected > 0.6 * expected
    intervals = [(b.change_mono_ns - a.change_mono_ns) / 1e9
                 for a, b in zip(updates, updates[1:], strict=False)]
    assert min(intervals) > 0.0287 - sample_ns / 1e9, "a held value published as new"
    # stamps of detected updates fall within one sample of the true change
    for update in updates:
        if not update.inferred:
            k = round((update.change_mono_ns / 1e9 - ranger.STARTUP_S) / period)
            true_change = ranger.change_time_s(k)
            assert abs(update.change_mono_ns / 1e9 - true_change) <= sample_ns / 1e9
    assert detector.period_ns == pytest.approx(period * 1e9, rel=0.05)


def test_detector_drops_a_lone_glitch():
    detector = UpdateDetector(0.0383, 0.0096, 0.004)
    t = 0
    out = []
    for v in [1.0] * 3 + [1.3] + [1.0] * 3:
        out.extend(detector.feed(v, t))
        t += 4_000_000
    assert out == [] and detector.glitches == 1


def test_sample_noise_above_the_threshold_never_outruns_the_sensor():
    ranger = SharpRanger(World([[1.0, -3, 1.0, 3]]), Pose2D(), GP2Y0A02, start_mono_ns=0,
                         seed=3, period_s=0.0383)
    detector = UpdateDetector(GP2Y0A02.update_period_s, GP2Y0A02.update_tolerance_s, 0.004)
    rng = random.Random(9)
    updates = []
    for i in range(750):   # 3 s at 250 SPS, with 8 mV RMS of converter noise
        t = i * 4_000_000
        updates.extend(detector.feed(ranger.volts(t) + rng.gauss(0, 0.008), t))
    stamps = [u.change_mono_ns for u in updates]
    assert stamps == sorted(stamps)
    gaps = [(b - a) / 1e9 for a, b in zip(stamps, stamps[1:], strict=False)]
    assert min(gaps) > 0.0287 - 0.005
    assert len(updates) <= 3.0 / 0.0287 + 1
    assert detector.early > 0   # the noise was there, and was not published
