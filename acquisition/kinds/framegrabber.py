"""Glue for ``kind = "framegrabber"``: an analog camera behind a V4L2 video decoder.

``port`` is the capture device: ``/dev/videoN`` (through linuxpy) or ``simv4l2://<socket>``
(the twin's device). Streams: ``image`` (``sensor_msgs/msg/Image``: mono8, bgr8, rgb8, or
yuv422 as captured) and ``camera_info`` (``sensor_msgs/msg/CameraInfo``, plumb_bob, the
intrinsics of the image as published: fx != fy when square-pixel resampling is off), one of
each per image: 25 Hz woven frames, 50 Hz with ``deinterlace = "bob"`` or ``"fields"``.
Stamps are the start of exposure of the image's (older) field.

The twin (:mod:`sims.video.grabber_twin`, run in a process of its own by
:mod:`sims.video.process`) is the same camera: it renders the shared world
through the configured lens (focal length, sensor, distortion) from the device's mount at
``camera_height_m`` (with the movers of the world's scenario, ``[sim] scenario``, painted in
and its light schedule applied), and digitises it either through the composite signal
(``twin_path = "analog"``: sync detection, a line-locked clock, requantisation) or straight
from the photo sites (``"fast"``). Its decoder samples at ``twin_sampling`` (bt601: 720
samples, pixel aspect 54/59; square: 768, 1/1).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from acquisition.device_config import Config, DeviceConfig
from acquisition.errors import ConfigError
from acquisition.kind import DeviceKind, Publication, SessionContext, require_port_unless_twin
from acquisition.threads import opencv_in_the_calling_thread
from bus import messages, schema
from bus.schema import Key
from drivers.video import source as v
from drivers.video.session import (
    DEINTERLACE,
    ENCODINGS,
    SQUARE_PIXELS,
    STANDARDS,
    FramegrabberSession,
    GrabberSettings,
    VideoFrame,
)
from drivers.video.simv4l2 import SCHEME

KEYS = (
    Key("port", (str,), "", "capture device: /dev/videoN or simv4l2://<socket>; required "
        "unless twin"),
    Key("input", (int,), 0, "video input index (VIDIOC_S_INPUT)", schema.in_range(0, 15)),
    Key("standard", (str,), "pal", "pal (CCIR 625/50) or ntsc (EIA 525/60)",
        schema.one_of(*STANDARDS)),
    Key("pixel_format", (str,), "GREY", "GREY, YUYV or UYVY",
        schema.one_of("GREY", "YUYV", "UYVY")),
    Key("field", (str,), "interlaced",
        "V4L2 field mode: interlaced, interlaced_tb, interlaced_bt, seq_tb, seq_bt, alternate, "
        "top, bottom (any: the driver chooses)",
        schema.one_of(*(k for k in v.FIELD_NAMES if k != "none"))),
    Key("width", (int,), 720, "width to ask for [px] (the driver may adjust; read back)",
        schema.in_range(16, 1920)),
    Key("height", (int,), 576, "height to ask for [px]: above one field's lines both fields",
        schema.in_range(16, 1080)),
    Key("buffers", (int,), 6, "MMAP buffers (4-8 at 25 frames/s with Python processing)",
        schema.in_range(2, 32)),
    Key("deinterlace", (str,), "weave",
        "weave (frames, 25 Hz), bob (fields line-doubled, 50 Hz) or fields (288-line images, "
        "50 Hz)", schema.one_of(*DEINTERLACE)),
    Key("square_pixels", (str,), "crop702",
        "crop702 (crop the 52 us picture, resample), crop704 (x 12/11), stretch (scale by the "
        "pixel aspect, crop centred) or none (keep the samples; fx != fy)",
        schema.one_of(*SQUARE_PIXELS)),
    Key("out_width", (int,), 768, "width after square-pixel resampling [px]",
        schema.in_range(16, 1920)),
    Key("encoding", (str,), "mono8", "published encoding: mono8, bgr8, rgb8 or yuv422 "
        "(untouched; published as ROS names it: yuv422 for UYVY, yuv422_yuy2 for YUYV)",
        schema.one_of(*ENCODINGS)),
    Key("exposure_s", (float,), 0.02,
        "integration time [s] (a field period without shutter); stamps are start of exposure",
        schema.in_range(1e-5, 0.04)),
    Key("focal_length_mm", (float,), 6.0, "lens focal length [mm]", schema.positive),
    Key("sensor_width_mm", (float,), 6.3917,
        "twin only: the width [mm] the 52 us line covers (4.8 x 767/576: square pixels at "
        "14.75 MHz)",
        schema.positive),
    Key("sensor_height_mm", (float,), 4.8, "sensor active height [mm] (one line per row)",
        schema.positive),
    Key("distortion", (list,), [0.0, 0.0, 0.0, 0.0, 0.0],
        "plumb_bob coefficients k1, k2, p1, p2, k3 (section 8.7.1)"),
    Key("rectification", (list,), [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "stereo calibration: CameraInfo R, the rotation from this camera's axes to the "
        "rectified pair's (9 numbers, row-major; e.g. R1 or R2 of cv2.stereoRectify)"),
    Key("projection", (list,), [],
        "stereo calibration: CameraInfo P, the rectified camera (12 numbers, row-major, in "
        "the published image's pixels; P[0][3] = -fx' B for the right camera); empty: "
        "[K | 0]"),
    Key("frame_timeout_s", (float,), 0.5, "wait for one buffer [s]", schema.in_range(0.05, 10)),
    Key("camera_height_m", (float,), 0.3, "twin only: lens height above the floor [m]",
        schema.in_range(0.01, 3.0)),
    Key("pitch_deg", (float,), 0.0, "twin only: camera pitch, positive down [deg]",
        schema.in_range(-60.0, 60.0)),
    Key("twin_sampling", (str,), "bt601", "twin only: decoder clock, bt601 (13.5 MHz) or "
        "square (14.75 MHz)", schema.one_of("bt601", "square")),
    Key("twin_path", (str,), "fast", "twin only: fast (sites to samples) or analog (the "
        "composite signal)", schema.one_of("fast", "analog")),
    Key("twin_colour", (bool,), False, "twin only: a colour camera (fast path only; the "
        "analog path is a monochrome CCIR camera)"),
    Key("twin_sites", (list,), [604, 576], "twin only: photo sites [columns, lines]"),
    Key("twin_snr_db", (float,), 50.0, "twin only: sensor signal-to-noise ratio [dB] (0: none)",
        schema.in_range(0.0, 100.0)),
    Key("twin_prnu", (float,), 0.01, "twin only: photo-response non-uniformity (peak-to-peak)",
        schema.in_range(0.0, 0.5)),
    Key("twin_defects", (int,), 4, "twin only: defective photo sites", schema.in_range(0, 1000)),
    Key("twin_smear", (bool,), True, "twin only: bright columns under saturated sites"),
    Key("twin_drift_ppm", (float,), 0.0, "twin only, analog: source line-rate error [ppm] "
        "(a video recorder: hundreds)", schema.in_range(-5000.0, 5000.0)),
    Key("fixed_mount", (bool,), False,
        "twin only: `mount` is a pose in the world (a wall camera), not on the robot"),
    Key("twin_scenario", (str,), "none",
        "twin only, deprecated: the scenario is the simulated world's ([sim] scenario, seen by "
        "every twin); accepted only when it names that one"),
    Key("twin_jitter_ns", (float,), 0.0, "twin only, analog: sampling jitter [ns rms]",
        schema.in_range(0.0, 100.0)),
)


class FramegrabberKind(DeviceKind):
    name = "framegrabber"
    keys = KEYS

    def settings(self, device: DeviceConfig) -> GrabberSettings:
        q = device.params
        return GrabberSettings(
            input_index=q["input"], standard=q["standard"], fourcc=q["pixel_format"],
            field=q["field"], width=q["width"], height=q["height"], buffers=q["buffers"],
            deinterlace=q["deinterlace"], square_pixels=q["square_pixels"],
            out_width=q["out_width"], encoding=q["encoding"], exposure_s=q["exposure_s"],
            focal_length_mm=q["focal_length_mm"], sensor_height_mm=q["sensor_height_mm"],
            distortion=tuple(float(x) for x in q["distortion"]),
            frame_timeout_s=q["frame_timeout_s"])

    def validate(self, config: Config, devices: Sequence[DeviceConfig]) -> None:
        for device in devices:
            q = device.params

            def refuse(key: str, message: str, device: DeviceConfig = device) -> None:
                raise ConfigError(config.path, message, device=device.name, key=key)

            require_port_unless_twin(config, device)
            if q["port"] and not (q["port"].startswith(SCHEME) or q["port"].startswith("/dev/")):
                refuse("port", f"must be /dev/videoN or {SCHEME}<socket>")
            if len(q["distortion"]) != 5 or not all(
                    isinstance(x, (int, float)) and math.isfinite(x) for x in q["distortion"]):
                refuse("distortion", "must be five numbers: k1, k2, p1, p2, k3")
            for key, n in (("rectification", 9), ("projection", 12)):
                value = q[key]
                if (value or key == "rectification") and (len(value) != n or not all(
                        isinstance(x, (int, float)) and math.isfinite(x) for x in value)):
                    refuse(key, f"must be {n} numbers (row-major)"
                           + ("" if key == "rectification" else ", or empty"))
            r = np.array(q["rectification"], dtype=float).reshape(3, 3)
            if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
                refuse("rectification", "must be a rotation (orthonormal, determinant +1)")
            if q["encoding"] == "yuv422" and q["pixel_format"] == "GREY":
                refuse("encoding", "yuv422 needs pixel_format YUYV or UYVY")
            if q["encoding"] == "yuv422" and q["square_pixels"] != "none":
                refuse("square_pixels", "yuv422 is published untouched: set square_pixels = "
                       "\"none\" (or publish mono8/bgr8/rgb8)")
            if q["field"] in ("top", "bottom") and q["deinterlace"] == "weave":
                refuse("deinterlace", f"field = {q['field']} captures one field: use bob or "
                       "fields")
            if q["twin_colour"] and q["twin_path"] == "analog":
                refuse("twin_colour", "the analog path is a monochrome CCIR camera")
            sites = q["twin_sites"]
            if len(sites) != 2 or not all(isinstance(x, int) for x in sites) \
                    or not 16 <= sites[0] <= 4096 or sites[1] != 576:
                refuse("twin_sites", "must be [columns, 576]: one CCIR line per sensor row, "
                       "16-4096 columns")
            half_fov = math.degrees(math.atan(q["sensor_height_mm"] / 2
                                              / q["focal_length_mm"]))
            if device.twin and abs(q["pitch_deg"]) + half_fov >= 89.0:
                refuse("pitch_deg", f"pitch {q['pitch_deg']} deg with a {half_fov:.0f} deg "
                       "half field of view looks past the vertical")
            if q["twin_scenario"] not in ("none", config.sim.scenario):
                refuse("twin_scenario", "the scripted scene belongs to the simulated world "
                       "now, so the laser, the sonars and the infrared rangers see its movers "
                       f"too: set scenario = \"{q['twin_scenario']}\" in [sim] (every camera "
                       "then paints it) and drop twin_scenario")
            if device.twin and q["standard"] != "pal":
                refuse("standard", "the twin is a CCIR 625/50 camera")

    def link_id(self, device: DeviceConfig) -> str:
        return device.name

    def period_s(self, device: DeviceConfig, link_size: int) -> float:
        standard = STANDARDS[device.params["standard"]]
        return standard.frame_s if device.params["deinterlace"] == "weave" else standard.field_s

    def nominal_hz(self, device: DeviceConfig, link_size: int) -> float | None:
        """Images a second: the video standard's frame rate for woven frames (PAL 25, NTSC
        29.97), its field rate with ``deinterlace = "bob"`` or ``"fields"`` (50, 59.94)."""
        return 1.0 / self.period_s(device, link_size)

    def streams(self, device: DeviceConfig) -> dict[str, str]:
        return {"image": messages.IMAGE, "camera_info": messages.CAMERA_INFO,
                "frame_info": messages.FRAME_INFO}

    def temperature_key(self, device: DeviceConfig) -> str:
        return ""

    # --- driver -------------------------------------------------------------------------------
    def build_session(self, devices: Sequence[DeviceConfig], port: str,
                      ctx: SessionContext) -> FramegrabberSession:
        (device,) = devices
        settings = self.settings(device)

        def make_source() -> Any:
            if port.startswith(SCHEME):
                from drivers.video.simv4l2 import SimV4l2Source
                return SimV4l2Source(port)
            from drivers.video.v4l2 import V4l2Source
            return V4l2Source(port)

        session = FramegrabberSession(make_source, settings, device.name, stop=ctx.stop)
        opencv_in_the_calling_thread()      # cv2 is imported by now (drivers.video)
        return session

    def to_publications(self, device: DeviceConfig, value: VideoFrame,
                        to_wall_ns: Callable[[int], int]) -> list[Publication]:
        stamp = to_wall_ns(value.stamp_mono_ns)
        image = np.ascontiguousarray(value.image)
        payload = messages.Image(header=messages.header(stamp, device.frame_id),
                                 height=value.height, width=value.width,
                                 encoding=value.encoding, is_bigendian=0,
                                 step=image.strides[0], data=image.reshape(-1))
        k = value.intrinsics
        q = device.params
        info = messages.camera_info(stamp, device.frame_id, value.width, value.height,
                                    k.fx, k.fy, k.cx, k.cy, k.distortion,
                                    r=q["rectification"], p=q["projection"] or None)
        eof_sec, eof_nsec = divmod(to_wall_ns(value.eof_mono_ns), 1_000_000_000)
        frame_info = messages.FrameInfo(
            header=messages.header(stamp, device.frame_id), sequence=value.sequence,
            gap=value.gap, dropped_total=value.dropped_total, field=value.field,
            error=value.error, end_of_frame=messages.Time(sec=eof_sec, nanosec=eof_nsec),
            pixel_aspect=float(value.pixel_aspect))
        return [Publication("image", messages.IMAGE, payload, stamp),
                Publication("camera_info", messages.CAMERA_INFO, info, stamp),
                Publication("frame_info", messages.FRAME_INFO, frame_info, stamp)]

    def status_fields(self, device: DeviceConfig, value: VideoFrame) -> dict[str, Any]:
        return {"sequence": value.sequence, "field": value.field, "error_flag": value.error,
                "pixel_aspect": f"{value.pixel_aspect.numerator}/"
                                f"{value.pixel_aspect.denominator}"}


FRAMEGRABBER = FramegrabberKind()
