"""The analog side of an ADC twin: the voltage at each input pin, from physics, with faults.

Every emulated converter (the fake IIO tree, the ADS1115 on a fake I2C bus, the MCP3008 on a
fake SPI device) samples one :class:`AnalogInputs` at the instant its conversion ends, so the
same physics feeds every backend. A pin is numbered as the converter numbers it (AIN0..AIN3,
CH0..CH7); a source is a function of CLOCK_MONOTONIC nanoseconds returning volts.

Pin faults, the ones a wiring harness shows:

* ``stuck``     the pin sits at a fixed voltage (default: far above any full scale, so the
  converter clips at its top code), as with a shorted sensor output;
* ``unplugged`` the pin floats: a few millivolts of noise around zero.
"""

from __future__ import annotations

import random
import threading
from collections.abc import Callable

VoltageSource = Callable[[int], float]

FLOATING_NOISE_V = 0.002
STUCK_HIGH_V = 100.0   # above every full scale: the converter clips


class AnalogInputs:
    """Voltages at a converter's pins; thread safe."""

    def __init__(self, seed: int = 0) -> None:
        self._sources: dict[int, VoltageSource] = {}
        self._stuck: dict[int, float] = {}
        self._unplugged: set[int] = set()
        self._lock = threading.Lock()
        self._rng = random.Random(seed)

    def connect(self, pin: int, source: VoltageSource) -> None:
        with self._lock:
            self._sources[pin] = source

    def driven(self, pin: int) -> bool:
        """Whether a source drives ``pin`` (connected, no fault)."""
        with self._lock:
            return pin in self._sources and pin not in self._unplugged and pin not in self._stuck

    def stick(self, pin: int, volts: float = STUCK_HIGH_V) -> None:
        """Hold ``pin`` at ``volts`` until :meth:`clear`."""
        with self._lock:
            self._stuck[pin] = volts

    def unplug(self, pin: int) -> None:
        """Let ``pin`` float (noise around zero) until :meth:`clear`."""
        with self._lock:
            self._unplugged.add(pin)

    def clear(self, pin: int | None = None) -> None:
        """Remove the faults of ``pin`` (all pins when None)."""
        with self._lock:
            if pin is None:
                self._stuck.clear()
                self._unplugged.clear()
            else:
                self._stuck.pop(pin, None)
                self._unplugged.discard(pin)

    def volts(self, pin: int, mono_ns: int) -> float:
        """Voltage of ``pin`` against ground at ``mono_ns`` [V]; an unconnected pin floats."""
        with self._lock:
            if pin in self._stuck:
                return self._stuck[pin]
            source = self._sources.get(pin)
            floating = pin in self._unplugged or source is None
            if floating:
                return self._rng.gauss(0.0, FLOATING_NOISE_V)
        return source(mono_ns)

    def differential(self, positive: int, negative: int | None, mono_ns: int) -> float:
        """``positive`` minus ``negative`` (ground when None) [V]."""
        value = self.volts(positive, mono_ns)
        return value if negative is None else value - self.volts(negative, mono_ns)
