import statistics

from sims.analog import STUCK_HIGH_V, AnalogInputs


def test_sources_faults_and_clear():
    pins = AnalogInputs(seed=1)
    pins.connect(0, lambda t: 1.25)
    pins.connect(1, lambda t: 0.5)
    assert pins.volts(0, 0) == 1.25
    assert pins.differential(0, 1, 0) == 0.75
    pins.stick(0)
    assert pins.volts(0, 0) == STUCK_HIGH_V
    pins.unplug(1)
    floating = [pins.volts(1, 0) for _ in range(200)]
    assert abs(statistics.mean(floating)) < 0.001
    assert 0.001 < statistics.stdev(floating) < 0.004
    pins.clear()
    assert pins.volts(0, 0) == 1.25 and pins.volts(1, 0) == 0.5


def test_unconnected_pin_floats():
    pins = AnalogInputs()
    assert abs(pins.volts(3, 0)) < 0.02
