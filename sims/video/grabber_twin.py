"""The frame-grabber twin: an analog camera in the shared world, and the decoder that
digitises it, served as a V4L2 capture device (:mod:`sims.video.v4l2_server`).

Per frame the camera renders the world from its mount on the robot through its lens
(:mod:`sims.video.camera`): the older field's sensor lines at that field's mid-exposure
instant, the newer field's 20 ms later, so motion combs a woven frame as it does on a real
interlaced camera. Sensor traits (noise, PRNU, defects, smear) apply to the photo sites. Then
one of two paths makes the samples:

- ``analog``: the sites become the CCIR composite signal in volts
  (:mod:`sims.video.composite`), and the grabber's front end (:mod:`sims.video.digitizer`)
  finds the syncs, locks its sample clock to the lines and samples, so requantisation,
  drift, jitter and loss of lock are real. A monochrome camera (the chapter's CCIR case).
- ``fast``: the same sites sampled at the same ideal instants without the signal
  (:mod:`sims.video.fastpath`), in colour if asked; tests compare it with the analog path.

Faults: ``silence(seconds)`` (no signal: sync lost, then the decoder re-locks), ``fault
("noisy", {"snr_db": x})`` (a noisy signal), ``unplug`` / ``replug`` (the device node goes
away); a consumer too slow to requeue buffers gets dropped frames and sequence gaps.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.video import source as v
from drivers.video.standards import PAL, scheme_for
from sims.scenario import Mover, Scenario
from sims.serial_twin import SimClock
from sims.video import fastpath, mover_kernels, pack_kernel
from sims.video.camera import (
    CameraModel,
    Lens,
    SensorGeometry,
    SensorTraits,
    apply_traits,
    atlas_for,
    traits_to_yuyv,
)
from sims.video.column_render import ColumnRenderer, applies_to
from sims.video.intruders import (
    RoomRange,
    occluders,
    paint_box,
    paint_movers,
    room_range,
    room_range_near,
    world_rays,
)
from sims.video.scene import Appearance, default_appearance
from sims.video.v4l2_server import GrabberDevice, GrabberServer
from sims.world import Pose2D, World

LUMA = np.array([0.299, 0.587, 0.114], np.float32)


def luma(rgb: np.ndarray) -> np.ndarray:
    """The luma (..., ) float32 of linear RGB ``rgb`` (..., 3) float32 with the BT.601 weights
    :data:`LUMA`: element by element, so a site's luma does not depend on how many sites are
    converted with it (a matrix product's summation may)."""
    return rgb[..., 0] * LUMA[0] + rgb[..., 1] * LUMA[1] + rgb[..., 2] * LUMA[2]

# A mover's box is clipped to points this far [m] in front of the camera's plane before it is
# projected (a person level with a camera on the robot straddles that plane).
NEAR_M = 1e-3


@dataclass(frozen=True)
class CameraSpec:
    """The camera and decoder the config describes (units: m, rad, mm, dB, ppm, ns, s)."""

    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)   # x, y [m], yaw [rad] on the robot
    height_m: float = 0.3
    pitch_rad: float = 0.0       # positive tilts the camera up (sims.video.camera)
    focal_length_mm: float = 6.0
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    sensor_mm: tuple[float, float] = (6.3917, 4.8)   # 4.8 x 767 / 576: square at 14.75 MHz
    sites: tuple[int, int] = (604, 576)
    sampling: str = "bt601"
    path: str = "fast"
    colour: bool = False
    snr_db: float | None = 50.0
    prnu: float = 0.01
    defects: int = 4
    smear: bool = True
    drift_ppm: float = 0.0
    jitter_ns: float = 0.0
    exposure_s: float = 0.02
    fixed: bool = False       # the mount is a pose in the world (a wall camera), not the robot's


class CameraProducer:
    """Makes the two fields of a frame in the device's format (a FrameProducer).

    A world with a scenario (:attr:`sims.world.World.scenario`) lights the room with the
    scenario's schedule and has its movers painted into every frame, by a fixed camera and
    by one on the robot alike: the same movers the world's rangers see. Per field and mover
    the painting costs about the sites the mover covers (:meth:`_paint`);
    ``reference_painting`` paints with :func:`sims.video.intruders.paint_movers` instead
    (the same frames, several times slower: the tests' and the bench's baseline).

    A level camera on the robot with an undistorted lens (the built-in robot's) renders its
    room with :class:`sims.video.column_render.ColumnRenderer` (a few times cheaper, within a
    fraction of a grey level of the reference); ``reference_rendering`` makes it use
    :meth:`sims.video.camera.CameraModel.render` as every other camera does. A monochrome
    camera renders one luma plane.
    """

    def __init__(self, spec: CameraSpec, world: World, appearance: Appearance | None = None,
                 seed: int = 0, reference_painting: bool = False,
                 reference_rendering: bool = False) -> None:
        self.spec = spec
        self.reference_painting = reference_painting
        self.reference_rendering = reference_rendering
        self.world: Any = _FixedView(world) if spec.fixed else world
        self.appearance = appearance or default_appearance(world)
        self.scenario: Scenario | None = world.scenario
        if self.scenario is not None:
            self.appearance = dataclasses.replace(self.appearance, lights=self.scenario.lights)
        self.standard = PAL
        self.scheme = scheme_for(PAL, spec.sampling)
        k1, k2, p1, p2, k3 = spec.distortion
        self.camera = CameraModel(
            SensorGeometry(sites_h=spec.sites[0], sites_v=spec.sites[1],
                           width_mm=spec.sensor_mm[0], height_mm=spec.sensor_mm[1]),
            Lens(spec.focal_length_mm, k1, k2, p1, p2, k3),
            Pose2D(*spec.mount), height_m=spec.height_m, pitch_rad=spec.pitch_rad)
        self.traits = SensorTraits(snr_db=spec.snr_db, prnu=spec.prnu, defects=spec.defects,
                                   smear=spec.smear, seed=seed)
        self.rng = np.random.default_rng(seed)
        self.signal_snr_db: float | None = None   # fault: extra noise on the cable
        self._encoder: Any = None
        self._digitizer: Any = None
        self.lost_fields = 0
        self.lock = threading.Lock()
        self._site_rays: np.ndarray | None = None
        self._site_ok: np.ndarray | None = None
        self._extents: tuple[np.ndarray, ...] | None = None
        self._rays: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._static: np.ndarray | None = None
        self._columns: ColumnRenderer | None = None
        self._canvas: np.ndarray | None = None
        self.painted = {"persons": 0, "small": 0}   # sites the movers covered, last frame

    def _camera_rays(self) -> np.ndarray:
        """Each site's undistorted ray (x, y, 1) in the camera frame, (rows, cols, 3), once."""
        if self._site_rays is None:
            cam = self.camera
            rows, cols = cam.sensor.shape
            cx, cy = cam.principal_point
            xd, yd = np.meshgrid((np.arange(cols) - cx) / cam.fx, (np.arange(rows) - cy) / cam.fy)
            x, y, ok = cam.lens.undistort(xd, yd)
            self._site_rays = np.stack([x, y, np.ones_like(x)], axis=-1)
            self._site_ok = ok
        return self._site_rays

    def _scene_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(world rays (rows, cols, 3), optical centre, room hit parameter) of a fixed
        camera, once: what the movers are painted against."""
        if self._rays is None:
            rot, tvec = self.camera.world_to_camera(self.world, 0.0)
            rays = self._camera_rays() @ rot   # R^T d, row vectors
            centre = -rot.T @ tvec
            reach = room_range(self.world, rays, centre, self.appearance.wall_height_m)
            self._rays = (rays, centre, reach)
        return self._rays

    def _ray_extents(self) -> tuple[np.ndarray, ...]:
        """(lowest, highest x of the sites' undistorted rays per column, the same of y per
        row), once: the sites a region of the normalised image plane can cover (sites beyond
        the distortion's fold, which image no ray, left out)."""
        if self._extents is None:
            rays = self._camera_rays()
            x, y, ok = rays[..., 0], rays[..., 1], self._site_ok
            self._extents = (np.where(ok, x, np.inf).min(axis=0),
                             np.where(ok, x, -np.inf).max(axis=0),
                             np.where(ok, y, np.inf).min(axis=1),
                             np.where(ok, y, -np.inf).max(axis=1))
        return self._extents

    def _box_rays(self, rows: slice, box: tuple[slice, slice], t: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | RoomRange]:
        """(world rays, optical centre, room hit parameter or RoomRange) of the sites ``box``
        of the field ``rows`` at ``t`` [s], for the reference painting: the fixed camera's
        from its cache; a camera on the robot's at the field's pose (:func:`world_rays`),
        the room asked only where the mover is hit."""
        if self.spec.fixed:
            rays, centre, reach = self._scene_rays()
            return rays[rows][box], centre, reach[rows][box]
        rot, tvec = self.camera.world_to_camera(self.world, t)
        rays = world_rays(self._camera_rays()[rows][box], rot)
        centre = -rot.T @ tvec
        return rays, centre, room_range_near(self.world, rays, centre,
                                             self.appearance.wall_height_m)

    def _mover_box(self, mover: Mover, tp: float, t: float, rows: slice
                   ) -> tuple[slice, slice] | None:
        """The sites (rows of the field ``rows``, columns) whose rays can meet ``mover``'s
        box at ``t`` [s] (period time ``tp``); None when it is out of view or behind the
        camera. The box is clipped to the half-space in front of the camera's plane and its
        vertices compared, undistorted, with the sites' rays, so a person beside or partly
        behind a camera on the robot costs no more than one in view."""
        faces = mover.faces(tp)
        corners = np.array([(x, y, z) for x, y in faces[:, :2] for z in (0.0, mover.height_m)])
        rot, tvec = self.camera.world_to_camera(self.world, t)
        cam = corners @ rot.T + tvec
        front = cam[:, 2] >= NEAR_M
        if not front.any():
            return None
        a, b = cam[front][:, None, :], cam[~front][None, :, :]
        cut = (NEAR_M - a[..., 2]) / (b[..., 2] - a[..., 2])   # front-behind pairs cross
        points = np.vstack([cam[front], (a + cut[..., None] * (b - a)).reshape(-1, 3)])
        xn, yn = points[:, 0] / points[:, 2], points[:, 1] / points[:, 2]
        x_lo, x_hi, y_lo, y_hi = self._ray_extents()
        cols = np.flatnonzero((x_hi >= xn.min()) & (x_lo <= xn.max()))
        lines = np.flatnonzero((y_hi[rows] >= yn.min()) & (y_lo[rows] <= yn.max()))
        if not (cols.size and lines.size):
            return None
        return slice(int(lines[0]), int(lines[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)

    def _static_view(self) -> np.ndarray:
        """What a fixed camera sees of the static room under unit light, rendered once."""
        if self._static is None:
            steady = dataclasses.replace(self.appearance, lights=lambda t: 1.0)
            self._static = self.camera.render(self.world, steady, 0.0)
        return self._static

    def _renderer(self) -> ColumnRenderer | None:
        """The column renderer of a level, undistorted camera on the robot (built once), or
        None: a fixed camera renders its room once, any other camera through
        :meth:`sims.video.camera.CameraModel.render`."""
        if self._columns is None and not self.spec.fixed and applies_to(self.camera):
            self._columns = ColumnRenderer(self.camera, atlas_for(self.world, self.appearance),
                                           colour=self.spec.colour)
        return self._columns

    def _render(self, rows: slice, t: float) -> np.ndarray:
        """One field's sensor lines ``rows`` at ``t`` [s] before the movers: (lines, sites, 3)
        for a colour camera, (lines, sites) luma for a monochrome one."""
        lights = np.float32(self.appearance.lights(t))
        if self.spec.fixed:      # a wall camera in a static room: the lights scale it
            lit = self._static_view()[rows] * lights
            return lit if self.spec.colour else luma(lit)
        columns = None if self.reference_rendering else self._renderer()
        if columns is not None:
            return columns.render(self.world, self.world.sensor_pose(self.camera.mount, t),
                                  float(lights), rows)
        image = self.camera.render(self.world, self.appearance, t, rows=rows)
        return image if self.spec.colour else luma(image)

    def _paint(self, image: np.ndarray, rows: slice, t: float) -> None:
        """Paint the world's movers in the room at ``t`` [s] into one field's sites
        ``image`` (the field's lines, sites_h[, 3]), each only within the box of sites its
        corners project to (:meth:`_mover_box`), in the order of the scenario's movers.

        :func:`sims.video.intruders.paint_box` does it in one pass over the box: a camera
        on the robot hands it the camera-frame rays it keeps (:meth:`_camera_rays`) and the
        field's rotation, so each site's world ray is made where it is used; the room is the
        floor, the ceiling and the walls that can stand between the camera and the mover
        (:func:`sims.video.intruders.occluders`: none, mostly). A fixed camera hands it its
        cached world rays and room (:meth:`_scene_rays`). A monochrome camera's movers are
        painted in colour into a scratch field and their luma copied over."""
        if self.scenario is None:
            return
        tp = self.scenario.period_time(t)
        gain = self.scenario.lights(t)
        mono = image.ndim == 2
        for mover in self.scenario.active(t):
            box = self._mover_box(mover, tp, t, rows)
            if box is None:
                continue
            kind = "persons" if mover.person else "small"
            canvas = image
            if mono:
                canvas = self._scratch(image.shape)
                canvas[box] = -1.0            # no colour is negative: unpainted sites
            if self.reference_painting:
                rays, centre, reach = self._box_rays(rows, box, t)
                self.painted[kind] += paint_movers(canvas[box], rays, centre, reach, [mover],
                                                   tp, gain)
            elif self.spec.fixed:
                rays, centre, reach = self._scene_rays()
                self.painted[kind] += paint_box(canvas, rays[rows], box, centre, mover, tp,
                                                gain, reach=reach[rows])
            else:
                rot, tvec = self.camera.world_to_camera(self.world, t)
                centre = -rot.T @ tvec
                walls = occluders(self.world.segments, centre, mover.faces(tp))
                self.painted[kind] += paint_box(
                    canvas, self._camera_rays()[rows], box, centre, mover, tp, gain, rot=rot,
                    walls=walls, wall_height_m=self.appearance.wall_height_m)
            if mono:
                region = canvas[box]
                hit = region[..., 0] >= 0.0
                image[box][hit] = luma(region[hit])

    def _scratch(self, shape: tuple[int, ...]) -> np.ndarray:
        """A colour field buffer (lines, sites, 3) float32 for painting a monochrome camera's
        movers, kept between fields."""
        if self._canvas is None or self._canvas.shape[:2] != shape:
            self._canvas = np.empty((*shape, 3), np.float32)
        return self._canvas

    # --- photo sites ---------------------------------------------------------------------
    def sites(self, t_first: float, t_second: float) -> np.ndarray:
        """The sensor image of one frame: each field's lines rendered at its own instant
        (PAL: the top field, even rows, first); float32 (lines, sites, 3) for a colour camera,
        (lines, sites) luma for a monochrome one (its traits apply to the one plane)."""
        return apply_traits(self.ideal_sites(t_first, t_second), self.traits, self.rng)

    def ideal_sites(self, t_first: float, t_second: float) -> np.ndarray:
        """:meth:`sites` before the sensor's traits: what the light puts on the sites."""
        sensor = self.camera.sensor
        shape = (sensor.sites_v, sensor.sites_h)
        image = np.empty((*shape, 3) if self.spec.colour else shape, np.float32)
        top_t, bottom_t = ((t_first, t_second) if self.standard.top_field_first
                           else (t_second, t_first))
        self.painted = {"persons": 0, "small": 0}
        for rows, t in ((slice(0, None, 2), top_t), (slice(1, None, 2), bottom_t)):
            image[rows] = self._render(rows, t)
            self._paint(image[rows], rows, t)     # a strided view: painted in place
        return image

    def warm_up(self) -> None:
        """Build the texture atlas and the per-site rays (about a second) and load the
        compiled painting of the movers, so the first frame after STREAMON (or the first
        with a person in view) is not late."""
        with self.lock:
            self.sites(0.0, self.standard.field_s)
            if self.scenario is not None:
                mover_kernels.kernel()
            if self.spec.colour:
                pack_kernel.sensor_kernel()

    # --- FrameProducer -----------------------------------------------------------------------
    def fields(self, frame: int, t_first: float, t_second: float,
               fmt: v.CaptureFormat) -> tuple[np.ndarray, np.ndarray] | None:
        with self.lock:
            if (self.spec.path != "analog" and self.spec.colour and self.signal_snr_db is None
                    and fmt.fourcc in ("YUYV", "UYVY")):
                ideal = self.ideal_sites(t_first, t_second)
                packed = self._fast_colour(ideal, fmt)
                if packed is not None:
                    return packed
                # not compiled here: the two steps, from the frame already rendered
                sites = apply_traits(ideal, self.traits, self.rng)
            else:
                sites = self.sites(t_first, t_second)
            if self.spec.path == "analog":
                return self._analog(sites, fmt)
            return self._fast(sites, fmt)

    def _fast_colour(self, ideal: np.ndarray, fmt: v.CaptureFormat
                     ) -> tuple[np.ndarray, np.ndarray] | None:
        """The fast path of a colour camera in one sweep from the ideal sites: the traits
        and the YUYV packing fused (:func:`sims.video.camera.traits_to_yuyv`, the same codes
        as :meth:`sites` then :meth:`_fast`); None where that cannot be compiled."""
        index, first, stop = fastpath.site_index_map(ideal.shape[1], self.standard,
                                                     self.scheme)
        yuyv = traits_to_yuyv(ideal, self.traits, self.rng, index, first, stop,
                              fastpath.YCC_CODES)
        if yuyv is None:
            return None
        return self._order(_swap_uyvy(yuyv) if fmt.fourcc == "UYVY" else yuyv)

    def _fast(self, sites: np.ndarray, fmt: v.CaptureFormat) -> tuple[np.ndarray, np.ndarray]:
        colour = sites.ndim == 3 and fmt.fourcc != "GREY"
        values = sites if colour or sites.ndim == 2 else luma(sites)
        if self.signal_snr_db is None:      # sampled and packed in one step
            if colour:
                yuyv = fastpath.sites_to_yuyv(values, self.standard, self.scheme)
                packed = _swap_uyvy(yuyv) if fmt.fourcc == "UYVY" else yuyv
            else:
                packed = self._pack_y(fastpath.sites_to_grey(values, self.standard,
                                                             self.scheme), fmt)
            return self._order(packed)
        samples = fastpath.sample_sites(values, self.standard, self.scheme)
        sigma = 10 ** (-self.signal_snr_db / 20)      # a noisy cable: noise on the samples
        samples = samples + self.rng.normal(0, sigma, samples.shape).astype(np.float32)
        return self._order(self._pack(samples, fmt, colour))

    def _analog(self, sites: np.ndarray, fmt: v.CaptureFormat
                ) -> tuple[np.ndarray, np.ndarray] | None:
        from sims.video.composite import CompositeEncoder
        from sims.video.digitizer import Digitizer

        if self._encoder is None:
            self._encoder = CompositeEncoder(self.standard, snr_db=self.signal_snr_db,
                                             seed=int(self.rng.integers(1 << 31)),
                                             line_rate_error_ppm=self.spec.drift_ppm)
            self._digitizer = Digitizer(self.standard, self.scheme, self._encoder.sim_rate_hz,
                                        jitter_ns=self.spec.jitter_ns,
                                        seed=int(self.rng.integers(1 << 31)))
        self._encoder.snr_db = self.signal_snr_db
        signal = self._encoder.encode_frame(sites if sites.ndim == 2 else luma(sites))
        got = self._digitizer.feed(signal)
        fields = {f.parity: f for f in got if f.locked}
        self.lost_fields += sum(1 for f in got if not f.locked)
        if "top" not in fields or "bottom" not in fields:
            return None
        y = [fields["top"].y, fields["bottom"].y]
        packed = [self._pack_y(f, fmt) for f in y]
        top, bottom = packed
        return (top, bottom) if self.standard.top_field_first else (bottom, top)

    def no_signal(self) -> None:
        """Feed the digitizer a frame of nothing (the camera unplugged from the grabber)."""
        with self.lock:
            if self._encoder is not None:
                self._digitizer.feed(self._encoder.no_signal(self.standard.frame_s))

    def _order(self, packed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        top, bottom = packed[0::2], packed[1::2]
        return (top, bottom) if self.standard.top_field_first else (bottom, top)

    def _pack(self, samples: np.ndarray, fmt: v.CaptureFormat, colour: bool) -> np.ndarray:
        """Float samples (lines, width[, 3]) to the buffer's bytes per line."""
        if colour:
            yuyv = fastpath.rgb_to_yuyv(samples)
            return _swap_uyvy(yuyv) if fmt.fourcc == "UYVY" else yuyv
        return self._pack_y(fastpath.quantise_y(samples), fmt)

    @staticmethod
    def _pack_y(y: np.ndarray, fmt: v.CaptureFormat) -> np.ndarray:
        if fmt.fourcc == "GREY":
            return y
        out = np.full((y.shape[0], 2 * y.shape[1]), 128, np.uint8)
        if fmt.fourcc == "YUYV":
            out[:, 0::2] = y
        else:
            out[:, 1::2] = y
        return out


class _FixedView:
    """The world as a camera fixed in it sees it: the same scene, the mount taken as a world
    pose (the robot's motion does not move it)."""

    def __init__(self, world: World) -> None:
        self._world = world

    def sensor_pose(self, mount: Pose2D, t: float) -> Pose2D:
        return mount

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)


def _swap_uyvy(yuyv: np.ndarray) -> np.ndarray:
    out = np.empty_like(yuyv)
    out[:, 0::2], out[:, 1::2] = yuyv[:, 1::2], yuyv[:, 0::2]
    return out


class GrabberTwin:
    """The twin as the daemon and ``percept sim`` run it: producer, device and server."""

    def __init__(self, name: str, path: str, spec: CameraSpec, world: World, clock: SimClock,
                 seed: int = 0, appearance: Appearance | None = None) -> None:
        self.name = name
        self.path = path
        self.producer = CameraProducer(spec, world, appearance, seed)
        self.device = GrabberDevice(self.producer, self.producer.scheme, PAL,
                                    exposure_s=spec.exposure_s,
                                    world_time=clock.world_time,
                                    epoch_ns=clock.start_mono_ns)   # genlocked cameras
        self.server = GrabberServer(path, self.device)

    def start(self) -> None:
        self.server.start()

    def close(self) -> None:
        self.server.close()

    # --- faults (from percept sim's stdin and tests) ---------------------------------------
    def silence(self, seconds: float) -> None:
        """No signal for ``seconds``: the decoder loses sync, then re-locks."""
        frames = max(1, math.ceil(seconds / PAL.frame_s))

        def lose() -> None:
            self.device.lose_signal(seconds)
            for _ in range(min(frames, 3)):
                self.producer.no_signal()

        self.server.call_soon(lose)

    def unplug(self, replug_after_s: float | None = None) -> None:
        self.server.unplug(replug_after_s)

    def replug(self) -> None:
        self.server.replug()

    def fault(self, name: str, request: dict[str, Any]) -> None:
        if name == "noisy":
            snr = request.get("snr_db")
            self.producer.signal_snr_db = None if snr is None else float(snr)
        else:
            raise ValueError(f"unknown fault {name!r} (noisy, silence, unplug, replug)")
