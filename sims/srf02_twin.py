"""Devantech SRF02 twin: up to sixteen sensors on one serial line (9600 8N2).

Each sensor answers only commands carrying its own address. A ranging command starts a
66 ms ranging cycle during which the sensor ignores the line (a ``get range`` sent too early
goes unanswered); afterwards ``0x5E`` returns the result, high byte first, and the
auto-transmit commands (0x53/0x54/0x55) send it by themselves. ``0x5D`` returns the version.
Fake ranging (0x56..0x58) listens without a burst: in the simulation nobody else is
pinging, so the result is 0 (no echo). Address changes (0xA0 0xAA 0xA5 new) are not modelled.
"""

from __future__ import annotations

import random
import time
from dataclasses import dataclass

from drivers.sonar import srf02
from drivers.sonar.sound import speed_of_sound
from sims.faults import FaultPlan
from sims.pty_line import PtyLine
from sims.serial_twin import SerialTwin, SimClock
from sims.sonar_physics import Beam, measured_range
from sims.world import World

VERSION = 6


@dataclass
class _Unit:
    address: int
    beam: Beam
    busy_until: float = 0.0
    result: int = 0
    auto_reply_at: float | None = None


class Srf02Twin(SerialTwin):
    """The sensors behind one SRF02 line, each keyed by its address."""

    def __init__(self, name: str, line: PtyLine, beams: dict[int, Beam], world: World,
                 clock: SimClock | None = None, faults: FaultPlan | None = None,
                 seed: int = 0, ranging_time_s: float = srf02.RANGING_TIME_S) -> None:
        super().__init__(name, line, 9600, 11, faults)
        for address in beams:
            if not 0 <= address <= srf02.MAX_ADDRESS:
                raise ValueError(f"SRF02 address must be 0..15, got {address}")
        self.units = {a: _Unit(a, b) for a, b in beams.items()}
        self.world = world
        self.clock = clock or SimClock()
        self.rng = random.Random(seed)
        self.ranging_time_s = ranging_time_s
        self.parser = srf02.CommandParser()
        self.ignored_commands = 0

    def _counts(self, unit: _Unit, name: srf02.Unit, now_ns: int) -> int:
        distance = measured_range(self.world, unit.beam, self.clock.world_time(now_ns), self.rng)
        if distance > srf02.MAX_RANGE_M:
            return 0
        distance = max(distance, srf02.MIN_RANGE_M)
        return name.counts_for_range(distance, speed_of_sound(self.world.air_temperature_c))

    def serve(self) -> None:
        now = time.monotonic()
        pending = [u.auto_reply_at for u in self.units.values() if u.auto_reply_at is not None]
        timeout = min([0.05, *[max(0.0, p - now) for p in pending]])
        data = self.line.read(timeout)
        for command in self.parser.feed(data):
            self._handle(command)
        now = time.monotonic()
        for unit in self.units.values():
            if unit.auto_reply_at is not None and now >= unit.auto_reply_at:
                unit.auto_reply_at = None
                self.send(self.faults.apply(srf02.encode_range(unit.result), b""), whole=True)

    def _handle(self, command: srf02.Command) -> None:
        unit = self.units.get(command.address)
        if unit is None:
            return  # another sensor's address: not ours to answer
        now = time.monotonic()
        if now < unit.busy_until:
            self.ignored_commands += 1
            return
        code = command.command
        if code in srf02.UNIT_BY_COMMAND:
            name = srf02.UNIT_BY_COMMAND[code]
            unit.result = self._counts(unit, name, time.monotonic_ns())
            unit.busy_until = now + self.ranging_time_s
            if code == name.auto_command:
                unit.auto_reply_at = unit.busy_until
        elif code in (srf02.FAKE_IN, srf02.FAKE_CM, srf02.FAKE_US):
            unit.result = 0
            unit.busy_until = now + self.ranging_time_s
        elif code == srf02.GET_VERSION:
            self.send(bytes((VERSION,)), whole=True)
        elif code == srf02.GET_RANGE:
            self.send(self.faults.apply(srf02.encode_range(unit.result), b""), whole=True)
        # BURST and unknown commands: no reply
