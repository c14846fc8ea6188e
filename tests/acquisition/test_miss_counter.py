"""Misses counted from arrival times: late readings that catch up are not lost, losses are."""

from __future__ import annotations

import pytest

from acquisition.miss_counter import MissCounter

MS = 1_000_000


def _count(gaps_ms: list[float], period_s: float = 0.02, outage_s: float = 0.5) -> int:
    counter = MissCounter(period_s, outage_s)
    t = 0.0
    counter.arrival(0)
    for gap in gaps_ms:
        t += gap
        counter.arrival(round(t * MS))
    return counter.missed


def test_a_steady_stream_misses_nothing():
    assert _count([20.0] * 100) == 0


def test_a_late_reading_that_catches_up_is_not_a_miss():
    # 31 ms late then 9 ms early: the old per-gap rule counted one, the span counts none
    assert _count([20, 20, 31, 9, 20, 20]) == 0
    assert _count([20, 32, 11, 21, 20]) == 0          # the catch-up itself a little late


def test_a_lost_reading_is_a_miss():
    assert _count([20, 20, 40, 20, 20]) == 1
    assert _count([20, 60, 20, 20]) == 2


def test_a_late_reading_then_a_loss_counts_the_loss():
    assert _count([31, 9, 20, 40, 20]) == 1


def test_a_stall_then_a_burst_of_the_held_readings_misses_nothing():
    # a USB adapter holds 10 frames of a 10 ms node for 110 ms, then delivers them at once
    gaps = [10] * 5 + [110] + [0.1] * 10 + [10] * 5
    assert _count(gaps, period_s=0.01) == 0


def test_a_stall_whose_readings_are_gone_counts_them():
    gaps = [10] * 5 + [110] + [10] * 30
    assert _count(gaps, period_s=0.01) == 10


def test_an_outage_counts_its_misses_for_good():
    # 1 s of silence at 20 ms: 49 missed, and a burst after it pays none back
    assert _count([20, 1000] + [1] * 20 + [20] * 5) == 49


@pytest.mark.parametrize("jitter_ms", [0.0, 4.0, 9.0])
def test_jittered_arrivals_on_a_fixed_schedule_miss_nothing(jitter_ms):
    # arrivals at n * 20 ms + a lateness alternating 0 and jitter (a host woken late)
    counter = MissCounter(0.02, 0.5)
    for n in range(200):
        late = jitter_ms if n % 3 == 1 else 0.0
        counter.arrival(round((n * 20 + late) * MS))
    assert counter.missed == 0


def test_lateness_past_half_a_period_on_a_fixed_schedule_misses_nothing():
    # 12 ms late at 20 ms (the gap 32 ms counts a miss until the next arrival at 8 ms)
    counter = MissCounter(0.02, 0.5)
    for n in range(201):            # the last arrival on time (a late last one is pending)
        late = 12.0 if n % 7 == 3 else 0.0
        counter.arrival(round((n * 20 + late) * MS))
    assert counter.missed == 0
