"""``percept snapshot OUTDIR``: PNG pictures of the robot now, from the bus.

Collects for ``--timeout`` seconds (default 3), then writes into OUTDIR:

    scan_<device>.png      each laser scan, robot frame, with the laser worker's walls
    map_<worker>.png       each occupancy grid (sonar_map worker)
    camera_<device>.png    each camera's latest frame, with the intruder worker's box and the
                           landmarks worker's detections (matched by stamp) when there are
    odometry.png           the odometry worker's path against the simulation's ground truth

Subscriptions are narrow (scans, device images, the workers' walls/map/odom/alarm/detections
streams, the ground truth) and payloads are decoded once, at the end, except odometry.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

from bus.errors import BusError

DEFAULT_TIMEOUT_S = 3.0
IMAGES_KEPT = 8          # per camera: the newest frames, to find one the workers saw


@dataclass
class Raw:
    """A sample's key, type, payload and attachment stamp [ns]."""

    key: str
    msgtype: str
    payload: bytes
    stamp_ns: int


@dataclass
class Collected:
    """What the subscriptions gathered, under one lock."""

    latest: dict[str, Raw] = field(default_factory=dict)       # scans, walls, maps
    images: dict[str, collections.deque] = field(default_factory=dict)
    overlays: dict[str, collections.deque] = field(default_factory=dict)   # alarms, landmarks
    paths: dict[str, list[Raw]] = field(default_factory=dict)   # odometry keys
    lock: threading.Lock = field(default_factory=threading.Lock)


def subscriptions(prefix: str) -> list[str]:
    """The key expressions a snapshot listens to."""
    p = prefix
    return [f"{p}/*/*/scan", f"{p}/*/*/image", f"{p}/processing/*/*/walls",
            f"{p}/processing/*/map", f"{p}/processing/*/odom", f"{p}/processing/*/alarm",
            f"{p}/processing/*/detections", f"{p}/sim/ground_truth/odom"]


def _on_sample(collected: Collected, sample: Any) -> None:
    """Zenoh callback: file the raw sample by type (no decoding, never blocks)."""
    from bus import attachment, messages

    key = str(sample.key_expr)
    msgtype = messages.msgtype_of(sample.encoding, key)
    if msgtype is None:
        return
    stamp = 0
    if sample.attachment is not None:
        with contextlib.suppress(ValueError):
            stamp = attachment.decode(sample.attachment.to_bytes()).time_ns
    raw = Raw(key, msgtype, sample.payload.to_bytes(), stamp)
    with collected.lock:
        if msgtype == messages.IMAGE:
            if key.split("/")[1] != "processing":
                collected.images.setdefault(key, collections.deque(maxlen=IMAGES_KEPT)).append(
                    raw)
        elif msgtype in (messages.INTRUDER_ALARM, messages.LANDMARK_DETECTIONS):
            collected.overlays.setdefault(key, collections.deque(maxlen=64)).append(raw)
        elif msgtype == messages.ODOMETRY:
            collected.paths.setdefault(key, []).append(raw)
        else:
            collected.latest[key] = raw


def _device(key: str) -> str:
    return key.split("/")[-2]


def _mount(config: Any, device: str) -> Any:
    from processing.laser import ScannerMount

    spec = config.device(device)
    if spec is None:
        return ScannerMount()
    x, y, yaw_deg = spec.mount
    return ScannerMount(x, y, math.radians(yaw_deg))


def render_all(collected: Collected, config: Any, outdir: str) -> list[tuple[str, str]]:
    """Decode what was collected and write the pictures; returns (path, what) pairs."""
    import numpy as np

    from bus import messages
    from percept import snapshot as snap
    from processing.laser import scan_to_points

    written: list[tuple[str, str]] = []
    with collected.lock:
        latest = dict(collected.latest)
        images = {k: list(v) for k, v in collected.images.items()}
        overlays = {k: list(v) for k, v in collected.overlays.items()}
        paths = {k: list(v) for k, v in collected.paths.items()}
    walls = {_device(k): messages.deserialize(r.payload, r.msgtype) for k, r in latest.items()
             if r.msgtype == messages.WALL_SEGMENTS}
    for key, raw in sorted(latest.items()):
        if raw.msgtype == messages.LASER_SCAN:
            scan = messages.deserialize(raw.payload, raw.msgtype)
            device = _device(key)
            points = scan_to_points(scan.ranges, scan.angle_min, scan.angle_increment,
                                    _mount(config, device), scan.range_min, scan.range_max)
            found = walls.get(device)
            segments = [(s.x1, s.y1, s.x2, s.y2) for s in found.segments] if found else []
            picture = snap.render_scan(points, segments, device=device,
                                       stamp_ns=messages.stamp_ns(scan.header),
                                       extent_m=None)
            path = os.path.join(outdir, f"scan_{device}.png")
            written.append((snap.write_png(path, picture), f"laser scan of {key}"))
        elif raw.msgtype == messages.OCCUPANCY_GRID:
            grid = messages.deserialize(raw.payload, raw.msgtype)
            worker = key.split("/")[-2]
            info = grid.info
            picture = snap.render_grid(np.asarray(grid.data), info.width, info.height,
                                       info.resolution, (info.origin.position.x,
                                                         info.origin.position.y),
                                       name=worker, stamp_ns=messages.stamp_ns(grid.header))
            path = os.path.join(outdir, f"map_{worker}.png")
            written.append((snap.write_png(path, picture), f"occupancy grid of {key}"))
    decoded_overlays = {k: [(r.stamp_ns, messages.deserialize(r.payload, r.msgtype))
                            for r in v] for k, v in overlays.items()}
    for key, frames in sorted(images.items()):
        written.append(_camera(key, frames, decoded_overlays, outdir))
    odom = {k: [messages.deserialize(r.payload, r.msgtype) for r in v]
            for k, v in paths.items()}
    truth = odom.pop(f"{config.bus.prefix}/sim/ground_truth/odom", None)
    runs = sorted(odom.items()) or ([("ground truth", [])] if truth else [])
    for key, poses in runs:
        last = (poses or truth or [None])[-1]
        worker = key.split("/")[-2] if poses else "ground truth"
        picture = snap.render_path(_poses(poses), _poses(truth) if truth else None,
                                   name=worker, stamp_ns=messages.stamp_ns(last.header))
        name = "odometry.png" if len(runs) == 1 else f"odometry_{worker}.png"
        what = (f"path of {key}" + (" against the ground truth" if truth else "")
                if poses else "the ground truth's path (no odometry on the bus)")
        written.append((snap.write_png(os.path.join(outdir, name), picture), what))
    return written


def _poses(odometry: list[Any]) -> Any:
    """(N, 3) x, y [m], yaw [rad] of Odometry messages."""
    import numpy as np

    from bus import messages

    return np.array([(m.pose.pose.position.x, m.pose.pose.position.y,
                      messages.yaw_from_quaternion(m.pose.pose.orientation))
                     for m in odometry], dtype=float).reshape(-1, 3)


def _camera(key: str, frames: list[Raw], overlays: dict[str, list[tuple[int, Any]]],
            outdir: str) -> tuple[str, str]:
    """The newest frame the workers' overlays share a stamp with (else the newest), drawn."""
    from bus import messages
    from percept import snapshot as snap

    device = _device(key)
    alarms: dict[int, Any] = {}
    marks: dict[int, Any] = {}
    for _, items in overlays.items():
        for stamp, message in items:
            if message.header.frame_id != device:
                continue
            if hasattr(message, "alarm"):
                alarms[stamp] = message
            else:
                marks[stamp] = message
    chosen = next((r for r in reversed(frames) if r.stamp_ns in alarms or r.stamp_ns in marks),
                  frames[-1])
    image = messages.deserialize(chosen.payload, chosen.msgtype)
    bgr = snap.image_to_bgr(image.encoding, image.width, image.height, image.step,
                            image.data, bool(image.is_bigendian))
    alarm = alarms.get(chosen.stamp_ns)
    boxes = ([(alarm.x, alarm.y, alarm.width, alarm.height,
               f"ALARM {alarm.changed_area_px:.0f} px2" if alarm.alarm else
               f"change {alarm.changed_area_px:.0f} px2")]
             if alarm is not None and alarm.width > 0 and alarm.height > 0 else [])
    found = marks.get(chosen.stamp_ns)
    landmarks = [(d.name, d.x, d.y) for d in found.detections] if found is not None else []
    note = "" if (alarm is not None or found is not None or not (alarms or marks)) else \
        "(no worker result for this frame)"
    picture = snap.render_camera(bgr, device=device, stamp_ns=messages.stamp_ns(image.header),
                                 encoding=image.encoding, boxes=boxes, landmarks=landmarks,
                                 note=note)
    path = os.path.join(outdir, f"camera_{device}.png")
    return snap.write_png(path, picture), f"latest frame of {key}"


def cmd_snapshot(args: argparse.Namespace, tools: SimpleNamespace) -> int:
    from bus.session import open_session
    from percept.snapshot import SnapshotError

    config = tools.load(args.config, args.listen)
    try:
        os.makedirs(args.outdir, exist_ok=True)
    except OSError as exc:
        print(f"percept snapshot: cannot create {args.outdir}: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    tools.install_signals(stop)
    collected = Collected()
    try:
        with open_session(config.bus, as_tool=True, wait_s=args.timeout, stop=stop) as session:
            subscribers = [session.declare_subscriber(
                key, lambda sample: _on_sample(collected, sample))
                for key in subscriptions(config.bus.prefix)]
            try:
                stop.wait(args.timeout)
            finally:
                for subscriber in subscribers:
                    subscriber.undeclare()
    except BusError as exc:
        print(f"percept snapshot: {exc}", file=sys.stderr)
        return 1
    started = time.monotonic()
    try:
        written = render_all(collected, config, args.outdir)
    except SnapshotError as exc:
        print(f"percept snapshot: {exc}", file=sys.stderr)
        return 1
    if not written:
        print(f"percept snapshot: nothing to draw came within {args.timeout:g} s "
              f"(connect {', '.join(config.bus.listen)})", file=sys.stderr)
        return 1
    for path, what in written:
        print(f"{path}: {what}")
    if args.verbose:
        print(f"rendered in {time.monotonic() - started:.2f} s", file=sys.stderr)
    return 0


def register(sub: Any, tools: SimpleNamespace) -> None:
    parser = tools.command(sub, "snapshot", "write PNG pictures of the robot now", """\
Listen to the bus for --timeout seconds, then write PNG pictures into OUTDIR: each laser
scan in the robot frame with the walls the laser worker found (scan_<device>.png), each
occupancy grid (map_<worker>.png), each camera's latest frame with the intruder box and the
landmarks when the workers found any (camera_<device>.png), and the odometry path against
the simulation's ground truth (odometry.png). Each is labelled with the device, the time,
the units and a scale.""")
    parser.add_argument("outdir", help="directory to write the PNG files into (made if "
                        "missing)")
    parser.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help="seconds to wait for the daemon, then to collect samples (the "
                             "odometry path covers them) (default: %(default)s)")
    tools.add_connect(parser)
    parser.set_defaults(func=lambda args: cmd_snapshot(args, tools))
