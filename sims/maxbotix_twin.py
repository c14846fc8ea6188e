"""MaxBotix MaxSonar twin: a free-running ranger on a pseudo-terminal.

Run it against its driver::

    line = PtyLine("/tmp/sonar0"); twin = MaxbotixTwin("sonar0", line, MODELS["LV"], world, beam)
    twin.start()          # the driver opens /tmp/sonar0 at 9600 8N1

Timing as the device: ready ``startup_s`` after power-up (HR models print their banner
first), then one burst every ``period_s``; the frame leaves ``transmit_offset`` after the burst
(LV: the last 4.7 ms of the 49 ms cycle) at 9600 baud, one byte every 1.04 ms. Values are
what the sensor would compute: uncompensated models convert the echo time with their fixed
speed of sound, readings closer than the minimum read the minimum, no echo reads the model's
no-target value.
"""

from __future__ import annotations

import math
import random
import time

from drivers.sonar.maxbotix import MaxbotixModel, encode
from drivers.sonar.sound import speed_of_sound
from sims.faults import FaultPlan
from sims.pty_line import PtyLine
from sims.serial_twin import SerialTwin, SimClock
from sims.sonar_physics import Beam, measured_range
from sims.world import World


def reported_value(model: MaxbotixModel, distance_m: float, air_temperature_c: float) -> int:
    """The number a ``model`` sensor sends for a reflector at ``distance_m`` (inf = none)."""
    if math.isinf(distance_m):
        return model.max_value
    assumed = model.assumed_speed
    if assumed is not None:
        distance_m = distance_m * assumed / speed_of_sound(air_temperature_c)
    value = round(distance_m / model.unit_m)
    if value >= model.no_target_value:
        return model.max_value
    return max(model.min_value, value)


class MaxbotixTwin(SerialTwin):
    """One MaxSonar: LV, XL, HRLV or HRXL."""

    def __init__(self, name: str, line: PtyLine, model: MaxbotixModel, world: World, beam: Beam,
                 clock: SimClock | None = None, faults: FaultPlan | None = None,
                 seed: int = 0) -> None:
        super().__init__(name, line, 9600, 10, faults)
        self.model = model
        self.world = world
        self.beam = beam
        self.clock = clock or SimClock()
        self.rng = random.Random(seed)
        self._booted = False
        self._next_burst = 0.0
        self.bursts: list[tuple[int, int]] = []  # (burst mono ns, value), last 64, for tests

    def on_plugged(self) -> None:
        super().on_plugged()
        self._booted = False  # replug = power cycle: boot again

    def boot(self) -> None:
        if self.wait_until(time.monotonic() + self.model.startup_s):
            return
        for line in self.model.banner:
            self.send(line.encode("ascii") + b"\r")
        self._booted = True
        self._next_burst = time.monotonic()

    def serve(self) -> None:
        if not self._booted:
            self.boot()
            return
        burst = self._next_burst
        if self.wait_until(burst):
            return
        if not self.line.plugged:
            return
        # the burst of the schedule, which the frame's timing below follows, even when the
        # thread woke late (the world is a function of time: measured as of then)
        burst_ns = round(burst * 1e9)
        distance = measured_range(self.world, self.beam, self.clock.world_time(burst_ns), self.rng)
        value = reported_value(self.model, distance, self.world.air_temperature_c)
        self.bursts = [*self.bursts[-63:], (burst_ns, value)]
        if self.wait_until(burst + self.model.transmit_offset_s(self.byte_time_s)):
            return
        self.send(self.faults.apply(encode(self.model, value)))
        # An absolute schedule keeps the period exact even though the LV's frame ends 0.5 ms
        # after the next burst is due; only a real stall (a whole period) skips cycles.
        self._next_burst = burst + self.model.period_s
        if time.monotonic() - self._next_burst > self.model.period_s:
            self._next_burst = time.monotonic()
