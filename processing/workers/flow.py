"""``flow``: optic flow, focus of expansion and time to contact (section 8.10).

Input: a camera's images (default ``camera_left``). Between consecutive frames (shrunk
``downscale`` times) :func:`processing.flow.lucas_kanade` estimates the flow on a grid every
``stride`` pixels (pyramidal, ``window`` px windows, the aperture problem flagged); the
vectors with full flow give the focus of expansion and the time to contact
(:func:`processing.flow.focus_of_expansion`, :func:`processing.flow.time_to_contact`).
Output ``flow`` (``percept_msgs/msg/OpticFlow``): the grid points and their flow in
full-resolution pixels per frame, validity (0 none, 1 full, 2 normal flow only), the frame
interval [s], the FOE [px], its fit residual [px], and tau [s]. The FOE and tau are NaN
when the field is no translation (the robot turning: the vectors miss any common point by
more than ``max_residual_rad`` as seen from it, or it falls outside the image) and tau is
negative when receding.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from acquisition import messages, schema
from acquisition.schema import Key
from processing import images
from processing.flow import (
    FLOW_FULL,
    flow_grid,
    flow_vectors,
    focus_of_expansion,
    lucas_kanade,
    time_to_contact,
)
from processing.worker import Worker
from processing.workers.camera_inputs import FACTORS, downscale


class FlowWorker(Worker):
    kind = "flow"
    default_inputs = ("{prefix}/framegrabber/camera_left/image",)
    keys = (
        Key("window", (int,), 15, "Lucas-Kanade window side [px, odd, after downscaling]",
            schema.in_range(3, 63)),
        Key("stride", (int,), 8, "grid step [px, after downscaling]", schema.in_range(1, 64)),
        Key("downscale", (int,), 2, "shrink frames this many times", schema.one_of(*FACTORS)),
        Key("levels", (int,), 3, "pyramid levels", schema.in_range(1, 6)),
        Key("min_vectors", (int,), 20, "full-flow vectors needed for an FOE and tau",
            schema.in_range(3, 100000)),
        Key("max_residual_rad", (float,), 0.2,
            "largest RMS miss of the vectors' lines at their FOE, as an angle seen from the "
            "FOE (residual / median distance of the vectors), for the field to count as a "
            "translation; the FOE must also lie within the image, +-25 %: a turning field has "
            "none, FOE and tau are NaN", schema.positive),
    )

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.previous: dict[str, tuple[int, np.ndarray]] = {}

    def handle(self, key: str, msgtype: str, message: Any, stamp_ns: int) -> None:
        if msgtype != messages.IMAGE:
            return
        q = self.params
        scale = q["downscale"]
        grey = downscale(images.to_grey(message), scale)
        last = self.previous.get(key)
        self.previous[key] = (stamp_ns, grey)
        if last is None or last[1].shape != grey.shape or stamp_ns <= last[0]:
            return
        dt = (stamp_ns - last[0]) / 1e9
        vx, vy, valid = lucas_kanade(last[1], grey, q["window"], stride=q["stride"],
                                     levels=q["levels"])
        points, flows = flow_vectors(vx, vy, valid, q["stride"], FLOW_FULL)
        foe = (math.nan, math.nan)
        tau = residual = math.nan
        if len(points) >= q["min_vectors"]:
            fx, fy, residual = focus_of_expansion(points, flows)
            h, w = grey.shape
            inside = -0.25 * w <= fx <= 1.25 * w and -0.25 * h <= fy <= 1.25 * h
            spread = float(np.median(np.hypot(points[:, 0] - fx, points[:, 1] - fy))) \
                if math.isfinite(fx) and math.isfinite(fy) else math.inf
            if inside and residual <= q["max_residual_rad"] * spread:
                foe = (fx, fy)
                tau = time_to_contact(points, flows, foe, dt)
            else:
                self.tally("not a translation (FOE outside or residual)")
            residual *= scale
        cols, rows = flow_grid(grey.shape, q["stride"])
        cols, rows = cols[: vx.shape[1]], rows[: vx.shape[0]]
        gx, gy = np.meshgrid(cols, rows)

        def full(a: np.ndarray) -> np.ndarray:   # to full-resolution pixel coordinates
            return ((a + 0.5) * scale - 0.5).astype(np.float32).reshape(-1)

        self.publish("flow", messages.OPTIC_FLOW, messages.TYPESTORE.types[messages.OPTIC_FLOW](
            header=messages.header(stamp_ns, message.header.frame_id),
            x=full(gx), y=full(gy), vx=(vx * scale).astype(np.float32).reshape(-1),
            vy=(vy * scale).astype(np.float32).reshape(-1),
            valid=valid.astype(np.uint8).reshape(-1), frame_interval=dt,
            foe_x=float((foe[0] + 0.5) * scale - 0.5), foe_y=float((foe[1] + 0.5) * scale - 0.5),
            foe_residual_px=float(residual),
            time_to_contact=float(tau) if tau is not None else math.nan,
            vectors_used=len(points)), stamp_ns)
