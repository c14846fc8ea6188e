"""The repeat limiter: the first line of a cause, then a count at most once a period."""

from __future__ import annotations

import logging

import pytest

from acquisition.log_limiter import RepeatLimiter, cause_of


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def rig(caplog):
    caplog.set_level(logging.WARNING, logger="test.limiter")
    clock = FakeClock()
    limiter = RepeatLimiter(period_s=30.0, clock=clock)
    return limiter, clock, logging.getLogger("test.limiter"), caplog


def messages(caplog):
    return [r.getMessage() for r in caplog.records]


def test_the_first_occurrence_is_logged_and_repeats_are_counted(rig):
    limiter, clock, logger, caplog = rig
    assert limiter.warning(logger, ("cam", "x"), "cam: no frame for %.2f s", 0.57)
    for _ in range(12):
        clock.now += 2.0
        assert not limiter.warning(logger, ("cam", "x"), "cam: no frame for %.2f s", 0.6)
    assert messages(caplog) == ["cam: no frame for 0.57 s"]
    clock.now = 130.0
    assert limiter.warning(logger, ("cam", "x"), "cam: no frame for %.2f s", 0.61)
    assert messages(caplog)[-1] == ("cam: no frame for 0.61 s "
                                    "(repeated 13 times in the last 30 s)")


def test_keys_are_limited_separately(rig):
    limiter, clock, logger, caplog = rig
    limiter.warning(logger, ("a", "x"), "a x")
    limiter.warning(logger, ("b", "x"), "b x")
    limiter.warning(logger, ("a", "y"), "a y")
    limiter.warning(logger, ("a", "x"), "a x")
    assert messages(caplog) == ["a x", "b x", "a y"]


def test_flush_reports_a_burst_that_stopped(rig):
    limiter, clock, logger, caplog = rig
    limiter.warning(logger, "k", "open: %s", "no such device")
    clock.now += 1
    limiter.warning(logger, "k", "open: %s", "no such device")
    clock.now += 1
    limiter.warning(logger, "k", "open: %s", "gone")
    assert limiter.flush() == 0                 # the period is not over
    clock.now = 100.0 + 30.0
    assert limiter.flush() == 1
    assert messages(caplog) == ["open: no such device",
                                "open: gone (repeated 2 times in the last 30 s)"]
    # the flushed line starts a new period: the next occurrence is counted, not written
    clock.now += 1
    assert not limiter.warning(logger, "k", "open: %s", "gone")
    assert limiter.flush() == 0


def test_a_cause_quiet_for_a_period_is_forgotten(rig):
    limiter, clock, logger, caplog = rig
    limiter.warning(logger, "k", "once")
    clock.now += 31
    assert limiter.flush() == 0                 # nothing suppressed: nothing to say
    clock.now += 1
    assert limiter.warning(logger, "k", "again")
    assert messages(caplog) == ["once", "again"]   # no count: a first occurrence again


def test_one_repeat_is_said_in_the_singular(rig):
    limiter, clock, logger, caplog = rig
    limiter.warning(logger, "k", "x")
    clock.now += 40
    limiter.warning(logger, "k", "x")
    assert messages(caplog)[-1] == "x (repeated 1 time in the last 40 s)"


def test_the_level_and_the_traceback_are_kept(rig):
    limiter, clock, logger, caplog = rig
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        limiter.log(logger, logging.ERROR, "k", "unexpected", exc_info=True)
    (record,) = caplog.records
    assert record.levelno == logging.ERROR and record.exc_info[0] is RuntimeError


def test_the_cause_masks_numbers():
    assert cause_of("no frame for 0.57 s") == cause_of("no frame for 0.61 s")
    assert cause_of("silent for 3.2 s") != cause_of("no frame for 3.2 s")
    assert (cause_of("/dev/ttyUSB0: [Errno 2] no such device")
            == "/dev/ttyUSB#: [Errno #] no such device")
