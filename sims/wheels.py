"""The robot's wheels in the shared world: shaft angles that agree with its pose.

A differential-drive robot with wheels of ``radius`` [m], ``base`` [m] apart, follows the
world's scripted path; each wheel turns by (forward distance -+ yaw change x base / 2) /
radius. The angles are integrated from world time 0 in 1 ms steps (cached, extended on
demand), so any encoder twin asking at any time gets the same, continuous answer. Angles are
in revolutions, signed (forward positive), as a shaft encoder sees them.
"""

from __future__ import annotations

import bisect
import math
import threading

from sims.world import World

STEP_S = 0.001
KEEP_STEPS = 5000   # 5 s of history; an older query gets the oldest angle kept


class WheelShafts:
    """Left and right wheel angles [rev] as functions of CLOCK_MONOTONIC time."""

    def __init__(self, world: World, start_mono_ns: int, radius_m: float = 0.05,
                 base_m: float = 0.30) -> None:
        self.world = world
        self.start_mono_ns = start_mono_ns
        self.radius_m = radius_m
        self.base_m = base_m
        self._times = [0.0]
        self._left = [0.0]
        self._right = [0.0]
        self._pose = world.robot_pose(0.0)
        self._lock = threading.Lock()

    def _extend(self, t: float) -> None:
        while self._times[-1] < t:
            t1 = self._times[-1] + STEP_S
            pose = self.world.robot_pose(t1)
            last = self._pose
            dx, dy = pose.x - last.x, pose.y - last.y
            forward = dx * math.cos(last.yaw) + dy * math.sin(last.yaw)
            dyaw = math.remainder(pose.yaw - last.yaw, math.tau)
            per_rev = math.tau * self.radius_m
            self._left.append(self._left[-1] + (forward - dyaw * self.base_m / 2) / per_rev)
            self._right.append(self._right[-1] + (forward + dyaw * self.base_m / 2) / per_rev)
            self._times.append(t1)
            self._pose = pose
        if len(self._times) > KEEP_STEPS * 2:
            # a long-running twin keeps the last few seconds only (queries come in time order)
            drop = len(self._times) - KEEP_STEPS
            del self._times[:drop], self._left[:drop], self._right[:drop]

    def revolutions(self, side: str, mono_ns: int) -> float:
        """Angle of the ``"left"`` or ``"right"`` wheel at ``mono_ns`` [rev], interpolated."""
        t = max(0.0, (mono_ns - self.start_mono_ns) / 1e9)
        with self._lock:
            self._extend(t)
            series = self._left if side == "left" else self._right
            i = min(max(bisect.bisect_right(self._times, t), 1), len(self._times) - 1)
            t0, t1 = self._times[i - 1], self._times[i]
            a0, a1 = series[i - 1], series[i]
        return a0 + (a1 - a0) * (t - t0) / (t1 - t0) if t1 > t0 else a1

    def shaft(self, side: str):   # noqa: ANN201 - a Callable[[int], float]
        """A shaft function for an encoder twin."""
        if side not in ("left", "right"):
            raise ValueError(f"a wheel is left or right, not {side!r}")
        return lambda mono_ns: self.revolutions(side, mono_ns)
