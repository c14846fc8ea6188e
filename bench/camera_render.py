"""What a frame costs each of the built-in robot's camera twins: the column renderer against the
reference renderer, in one run.

Cameras as ``percept/default_robot.toml`` has them (their twins' specs built by the
framegrabber kind itself): ``camera_left`` (colour, YUYV), ``camera_right`` (monochrome, GREY),
both on the robot 0.35 m up, level, undistorted; ``camera_security`` (fixed on the wall,
pitched, wide lens: its room is rendered once, by the reference renderer either way). The
security scenario's people and mouse, lights and drift as in the built-in robot, the robot on
its path. Measured: the CPU time of the twin's thread for
:meth:`sims.video.grabber_twin.CameraProducer.fields` (both fields at their own instants,
movers painted, sensor traits, sampling, packing) over 125 frames (5 s of the scenario), the
reference (``reference_rendering=True``: :meth:`sims.video.camera.CameraModel.render` and the
traits and packing as they were, numpy) and ours interleaved frame by frame, so a change of the
machine's load hits both alike. CPU time, not wall time: the machine is shared. OpenCV runs one
thread, as a camera process on a loaded 2-core robot computer effectively does. Printed:
median and 90th percentile [ms] per frame, the ratio, and the share of one core at 25
frames/s.
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drivers.video import source as v  # noqa: E402
from percept.config import load_default  # noqa: E402
from sims.twins import build_world  # noqa: E402
from sims.video import exposure_kernel, pack_kernel  # noqa: E402
from sims.video.grabber_twin import CameraProducer  # noqa: E402

FRAMES = 125
FRAME_S = 0.04
FORMATS = {"GREY": v.CaptureFormat(720, 576, "GREY", v.FIELD_INTERLACED, 720, 720 * 576),
           "YUYV": v.CaptureFormat(720, 576, "YUYV", v.FIELD_INTERLACED, 1440, 1440 * 576)}


class _Unpatched:
    """The numpy traits and packing for the reference (the compiled passes switched off)."""

    def __enter__(self) -> None:
        self.saved = exposure_kernel.kernel, pack_kernel.kernel, pack_kernel.sensor_kernel
        exposure_kernel.kernel = pack_kernel.kernel = pack_kernel.sensor_kernel = lambda: None

    def __exit__(self, *exc: object) -> None:
        exposure_kernel.kernel, pack_kernel.kernel, pack_kernel.sensor_kernel = self.saved


def camera_specs() -> dict[str, tuple[object, str]]:
    """(twin spec, V4L2 pixel format) of each framegrabber device of the built-in robot."""
    from sims.twin_kinds.framegrabber import camera_spec

    config = load_default()
    specs = {}
    for device in config.devices:
        if device.kind == "framegrabber":
            specs[device.name] = (camera_spec(device), device.params["pixel_format"])
    return specs


def run() -> dict[str, dict[str, list[float]]]:
    cv2.setNumThreads(1)
    world = build_world(load_default().sim)
    out: dict[str, dict[str, list[float]]] = {}
    for name, (spec, fourcc) in camera_specs().items():
        fmt = FORMATS[fourcc]
        producers = {"reference": CameraProducer(spec, world, seed=1, reference_rendering=True),
                     "ours": CameraProducer(spec, world, seed=1)}
        for producer in producers.values():
            producer.warm_up()
        times: dict[str, list[float]] = {label: [] for label in producers}
        for frame in range(FRAMES):
            t = 30.0 + frame * FRAME_S        # the person crossing, the lights dimming
            for label, producer in producers.items():
                start = time.thread_time()
                if label == "reference":
                    with _Unpatched():
                        producer.fields(frame, t, t + FRAME_S / 2, fmt)
                else:
                    producer.fields(frame, t, t + FRAME_S / 2, fmt)
                times[label].append((time.thread_time() - start) * 1e3)
        out[name] = times
    return out


def main() -> None:
    results = run()
    print(f"camera twin frame, CPU ms (median / p90), {FRAMES} frames each, load "
          f"{os.getloadavg()[0]:.1f}")
    print(f"{'camera':<16} {'reference':>16} {'ours':>16} {'ratio':>6} {'core at 25/s':>13}")
    for name, times in results.items():
        ref, ours = (np.array(times[k]) for k in ("reference", "ours"))
        print(f"{name:<16} {np.median(ref):>7.2f} / {np.percentile(ref, 90):>6.2f} "
              f"{np.median(ours):>7.2f} / {np.percentile(ours, 90):>6.2f} "
              f"{np.median(ref) / np.median(ours):>5.1f}x "
              f"{np.median(ours) * 25 / 10:>5.1f} % (was {np.median(ref) * 25 / 10:.0f} %)")


if __name__ == "__main__":
    main()
