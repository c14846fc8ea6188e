"""``stereo``: disparity and depth from a rectified camera pair (section 8.9).

Inputs: the left and right cameras' images and the left camera_info (defaults
``camera_left`` and ``camera_right`` of the built-in robot, genlocked: a pair is two images
with the same stamp). Both are shrunk ``downscale`` times, matched by
:func:`processing.stereo.disparity` (normalised correlation, dynamic programming with
occlusions, left-right check), and published as ``sensor_msgs/Image`` 32FC1 on
``disparity`` [px of the published image] and ``depth`` [m] (NaN where no match is trusted),
with the left camera's focal length scaled to the published size.
"""

from __future__ import annotations

from typing import Any

from acquisition import messages, schema
from acquisition.schema import Key
from processing import images
from processing.stereo import depth, disparity
from processing.worker import Worker
from processing.workers.camera_inputs import CameraInfos, camera_of, downscale

PAIR_TOLERANCE_NS = 2_000_000   # genlocked cameras: stamps agree to well under a field


class StereoWorker(Worker):
    kind = "stereo"
    default_inputs = ("{prefix}/framegrabber/camera_left/image",
                      "{prefix}/framegrabber/camera_right/image",
                      "{prefix}/framegrabber/camera_left/camera_info")
    keys = (
        Key("left", (str,), "camera_left", "the left (reference) camera's device name"),
        Key("right", (str,), "camera_right", "the right camera's device name"),
        Key("baseline_m", (float,), 0.12, "distance between the optical centres [m]",
            schema.positive),
        Key("max_disparity", (int,), 64, "largest disparity searched [px, full resolution]",
            schema.in_range(4, 512)),
        Key("downscale", (int,), 2, "shrink both images this many times before matching",
            schema.in_range(1, 8)),
        Key("window", (int,), 5, "correlation window side [px, odd]", schema.in_range(3, 31)),
    )

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.infos = CameraInfos()
        self.waiting: dict[str, tuple[int, Any]] = {}

    def handle(self, key: str, msgtype: str, message: Any, stamp_ns: int) -> None:
        if self.infos.offer(key, msgtype, message) or msgtype != messages.IMAGE:
            return
        camera = camera_of(key)
        side = "left" if camera == self.params["left"] else "right"
        other = "right" if side == "left" else "left"
        partner = self.waiting.get(other)
        if partner is None or abs(partner[0] - stamp_ns) > PAIR_TOLERANCE_NS:
            if partner is not None and partner[0] < stamp_ns:
                self.tally("unpaired image")
                del self.waiting[other]
            self.waiting[side] = (stamp_ns, message)
            return
        del self.waiting[other]
        left, right = (message, partner[1]) if side == "left" else (partner[1], message)
        info = self.infos.get(self.params["left"])
        if info is None:
            self.tally("no camera_info yet")
            return
        scale = self.params["downscale"]
        grey_l = downscale(images.to_grey(left), scale)
        grey_r = downscale(images.to_grey(right), scale)
        d = disparity(grey_l, grey_r, max(4, self.params["max_disparity"] // scale),
                      window=self.params["window"])
        focal_px = info[0][0, 0] / scale
        z = depth(d, focal_px, self.params["baseline_m"])
        frame = left.header.frame_id
        self.publish("disparity", messages.IMAGE, images.message(d, "32FC1", stamp_ns, frame),
                     stamp_ns)
        self.publish("depth", messages.IMAGE, images.message(z, "32FC1", stamp_ns, frame),
                     stamp_ns)
