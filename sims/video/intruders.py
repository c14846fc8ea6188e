"""The security camera's scripted scene: people and mice walking through the room, and the
lights switched off and drifting (section 8.7: an intruder detector must tell them apart).

Movers are vertical boxes that the camera twins paint into their views by ray casting: each
site's ray is intersected with the room (once, for a fixed camera) and with every mover's
faces at the frame's instant, and the nearer wins. Movers are seen by cameras only: the
range sensors' world (:mod:`sims.world`) stays static (a limitation, documented in README).

Timeline of :func:`security_scenario`, repeating every ``period_s`` = 60 s:

- 8-14 s: a person (0.45 x 0.3 x 1.75 m) walks across the room at 1 m/s;
- 18-21 s: a mouse (0.10 x 0.05 x 0.05 m) runs along the floor;
- 26-30 s: the lights are switched to 30 %, then on again;
- 40-46 s: a person walks the other way;
- always: a slow drift of the light, 1 +- 0.1 over the period.

Units: metres, seconds; colours linear RGB. Pure functions of time, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sims.world import World

# person: legs, torso, head colours and the heights [m] where they change
_LEGS, _TORSO, _HEAD = (0.10, 0.12, 0.30), (0.55, 0.12, 0.10), (0.75, 0.55, 0.45)


@dataclass(frozen=True)
class Mover:
    """A box ``width_m`` (across its path) x ``depth_m`` (along it) x ``height_m`` that moves
    from ``start`` to ``end`` (world x, y [m]) between ``t0`` and ``t1`` [s] of the period;
    ``person`` paints legs, torso and head, otherwise a flat ``rgb``."""

    start: tuple[float, float]
    end: tuple[float, float]
    t0: float
    t1: float
    width_m: float
    depth_m: float
    height_m: float
    person: bool = True
    rgb: tuple[float, float, float] = (0.35, 0.33, 0.30)

    def pose(self, t: float) -> tuple[float, float, float] | None:
        """(x, y, heading) at period time ``t``, or None when not in the room."""
        if not self.t0 <= t <= self.t1:
            return None
        a = (t - self.t0) / (self.t1 - self.t0)
        (x0, y0), (x1, y1) = self.start, self.end
        return x0 + a * (x1 - x0), y0 + a * (y1 - y0), math.atan2(y1 - y0, x1 - x0)

    def faces(self, t: float) -> np.ndarray | None:
        """The box's four vertical faces at ``t``: (4, 4) ``[x1, y1, x2, y2]``."""
        pose = self.pose(t)
        if pose is None:
            return None
        x, y, heading = pose
        c, s = math.cos(heading), math.sin(heading)
        half_d, half_w = self.depth_m / 2, self.width_m / 2
        corners = [(x + c * dx - s * dy, y + s * dx + c * dy)
                   for dx, dy in ((-half_d, -half_w), (half_d, -half_w), (half_d, half_w),
                                  (-half_d, half_w))]
        return np.array([[*corners[k], *corners[(k + 1) % 4]] for k in range(4)])

    def colour_at(self, z: np.ndarray) -> np.ndarray:
        """Linear RGB (N, 3) of the box's surface at heights ``z`` [m]."""
        if not self.person:
            return np.broadcast_to(np.array(self.rgb, np.float32), (len(z), 3))
        h = self.height_m
        return np.where((z < 0.48 * h)[:, None], np.array(_LEGS, np.float32),
                        np.where((z < 0.87 * h)[:, None], np.array(_TORSO, np.float32),
                                 np.array(_HEAD, np.float32))).astype(np.float32)


@dataclass(frozen=True)
class Scenario:
    """Movers and a light schedule repeating every ``period_s``."""

    movers: tuple[Mover, ...]
    dark: tuple[tuple[float, float, float], ...] = ()   # (t0, t1, level) lights switched
    drift: float = 0.1                                  # slow drift amplitude
    period_s: float = 60.0

    def lights(self, t: float) -> float:
        """Global illumination gain at world time ``t``."""
        tp = t % self.period_s
        level = 1.0 + self.drift * math.sin(2 * math.pi * t / self.period_s)
        for t0, t1, dark in self.dark:
            if t0 <= tp < t1:
                level *= dark
        return level

    def active(self, t: float) -> list[Mover]:
        tp = t % self.period_s
        return [m for m in self.movers if m.pose(tp) is not None]

    def truth(self, t: float) -> dict[str, object]:
        """What the scene holds at ``t``: persons and small movers present, the light."""
        movers = self.active(t)
        return {"persons": sum(m.person for m in movers),
                "small": sum(not m.person for m in movers), "lights": self.lights(t)}


def security_scenario(room: World) -> Scenario:
    """The built-in timeline (module docstring) for :func:`sims.world.default_world`'s room
    (6 x 4 m): people cross at y = 3.3 m, the mouse runs along y = 1.5 m."""
    person = dict(width_m=0.45, depth_m=0.3, height_m=1.75)
    return Scenario(
        movers=(Mover((0.3, 3.3), (5.3, 3.3), 8.0, 14.0, **person),
                Mover((0.8, 1.5), (3.8, 1.5), 18.0, 21.0, 0.05, 0.10, 0.05, person=False),
                Mover((5.3, 3.0), (0.3, 3.0), 40.0, 46.0, **person)),
        dark=((26.0, 30.0, 0.3),))


def _face_hits(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, centre: np.ndarray,
               face: np.ndarray, height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(ray parameter, hit) of rays from ``centre`` along (dx, dy, dz) with the vertical face
    over segment ``face`` = [x1, y1, x2, y2] from the floor up to ``height_m``."""
    x1, y1, x2, y2 = face
    ex, ey = x2 - x1, y2 - y1
    wx, wy = x1 - centre[0], y1 - centre[1]
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (wx * ey - wy * ex) / denom
        s = (wx * dy - wy * dx) / denom
    z = centre[2] + lam * dz
    return lam, (lam > 0) & (s >= 0) & (s <= 1) & (z >= 0) & (z <= height_m)


def paint_movers(image: np.ndarray, rays_world: np.ndarray, centre: np.ndarray,
                 room_range: np.ndarray, movers: Sequence[Mover], t: float,
                 gain: float) -> int:
    """Paint the movers present at period time ``t`` into ``image`` (rows, cols[, 3]) in
    place, where a site's ray (``rays_world`` (rows, cols, 3), from ``centre``) meets a mover
    nearer than the room (``room_range``, the ray parameter of the room's first hit).
    Returns the number of sites painted."""
    painted = 0
    dx, dy, dz = rays_world[..., 0], rays_world[..., 1], rays_world[..., 2]
    for mover in movers:
        faces = mover.faces(t)
        if faces is None:
            continue
        best = np.full(dx.shape, np.inf)
        shade = np.zeros(dx.shape)
        for face in faces:
            lam, hit = _face_hits(dx, dy, dz, centre, face, mover.height_m)
            nearer = hit & (lam < best)
            x1, y1, x2, y2 = face
            ex, ey = x2 - x1, y2 - y1
            best = np.where(nearer, lam, best)
            normal = np.array([ey, -ex]) / math.hypot(ex, ey)
            cosine = np.abs(dx * normal[0] + dy * normal[1]) / np.hypot(dx, dy)
            shade = np.where(nearer, 0.55 + 0.45 * cosine, shade)
        visible = best < room_range
        if not visible.any():
            continue
        z = centre[2] + best[visible] * dz[visible]
        colour = mover.colour_at(z) * (gain * shade[visible])[:, None]
        if image.ndim == 3:
            image[visible] = colour
        else:
            image[visible] = colour @ np.array([0.299, 0.587, 0.114], np.float32)
        painted += int(visible.sum())
    return painted


def room_range(world: World, rays_world: np.ndarray, centre: np.ndarray,
               wall_height_m: float) -> np.ndarray:
    """The ray parameter of each site's first hit in the static room: walls (up to the wall
    height), the floor (z = 0) or the ceiling (the wall height)."""
    dx, dy, dz = rays_world[..., 0], rays_world[..., 1], rays_world[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(dz < 0, -centre[2] / dz,
                        np.where(dz > 0, (wall_height_m - centre[2]) / dz, np.inf))
    for face in world.segments:
        lam, hit = _face_hits(dx, dy, dz, centre, face, wall_height_m)
        best = np.where(hit & (lam < best), lam, best)
    return best
