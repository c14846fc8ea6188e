"""Square pixels done right, and the camera intrinsics that go with the pixels. No I/O.

Coordinates (ROS / OpenCV): pixel ``(u, v)`` has its centre at integer ``u, v``; column ``u``
covers ``[u - 0.5, u + 0.5)``, so a ``W`` wide image spans ``[-0.5, W - 0.5]`` and its
geometric centre is ``(W - 1) / 2``. In a captured line, column ``k`` is sample ``k``, taken at
``first_sample_s + k / clock_hz`` after 0H (:mod:`drivers.video.standards`); fractional input
coordinates are times in between. The analog picture is the window ``(first, width)`` of
:func:`~drivers.video.standards.active_window`: BT.601 PAL ``(9.0, 702.0)``, centre 360.0.

Pixel aspect ``pixel_aspect_yx`` is V4L2's **y / x** (pixel height over width, 54/59 for BT.601
PAL: a sample is wider than a line is tall).

Resampling is horizontal only (rows stay rows). Output column ``u`` takes input coordinate::

    x = x_offset + u / x_scale

``x_scale`` = output columns per input sample, ``x_offset`` = the input coordinate of output
column 0's centre. The output's pixel aspect (y / x) is ``pixel_aspect_yx * x_scale``. Methods
(reference section 2; ``W`` = input width, ``N`` = ``out_width``):

- ``"crop702"`` (option b): ``x_scale = 1 / pixel_aspect`` (exactly square), the analog
  window's centre onto the output's centre ``(N - 1) / 2``. With 54/59 the 702-sample window
  becomes 767 columns (52 us x 14.75 MHz); ``N = 768`` adds 0.46 samples either side, ``N = 767``
  is the window exactly.
- ``"crop704"`` (option c): ``x_scale = 12 / 11``, the central 704 samples -> 768 (the H.264 /
  MPEG convention; output pixel aspect 648/649, 0.15 % from square).
- ``"stretch"`` (option a): ``x_scale = 1 / pixel_aspect``, all ``W`` columns (720 -> 786.7),
  cropped centred (the line's centre ``(W - 1) / 2``) to ``N``.
- ``"none"`` (option d): no resampling; the anisotropy goes into the intrinsics (fx != fy).

NOT here: the naive 720 -> 768 stretch (x 16/15), which is 2.4 % too narrow against 59/54.

Intrinsics: ``fy = f * lines / sensor_height`` (an image row is one sensor line of a frame, two
of a field), ``fx = fy * pixel_aspect_yx`` of the *image's* pixels (BT.601 720 wide: 54/59, fx <
fy: a wide pixel sees more of the scene), principal point at the analog window's centre
horizontally (the optical axis is at the centre of the sensor, whose width is the 52 us line)
and at the vertical centre of the frame. Camera frame: x right, y down, z forward.
"""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np

METHODS = ("crop702", "crop704", "stretch", "none")
NOMINAL_ASPECT_704 = Fraction(12, 11)   # 704 samples x 12/11 = 768


class SquarePixelResampler:
    """Horizontal resampling of ``width x height`` images to (near) square pixels.
    ``window`` = ``(first, width)`` of the analog picture in input samples (required by
    ``"crop702"``). The transform is built once; :meth:`apply` runs ``cv2.warpAffine`` with it
    (the map is affine in x and the identity in y; warpAffine's fixed-point inner loop, 1/32
    px, measured 4-6x faster than ``cv2.remap`` with precomputed CV_16SC2 maps, which
    :meth:`maps` still supplies)."""

    def __init__(self, width: int, height: int, pixel_aspect_yx: Fraction,
                 window: tuple[float, float] | None, method: str, out_width: int = 768,
                 interpolation: int = cv2.INTER_LINEAR) -> None:
        if method not in METHODS:
            raise ValueError(f"method {method!r} not one of {METHODS}")
        if interpolation == cv2.INTER_AREA:
            raise ValueError("cv2.remap has no INTER_AREA; use INTER_LINEAR or INTER_CUBIC")
        self.width, self.height = width, height
        self.pixel_aspect_yx = Fraction(pixel_aspect_yx)
        self.window = window
        self.method = method
        self.interpolation = interpolation
        centre_in = (width - 1) / 2.0
        if method == "none":
            scale, self.out_width = Fraction(1), width
        elif method == "crop704":
            scale, self.out_width = NOMINAL_ASPECT_704, out_width
        else:
            scale, self.out_width = 1 / self.pixel_aspect_yx, out_width
        if method == "crop702":
            if window is None:
                raise ValueError("crop702 needs the analog window (active_window())")
            centre_in = window[0] + window[1] / 2.0
        self.x_scale_exact = scale
        self.x_scale = float(scale)
        self.x_offset = 0.0 if method == "none" else \
            centre_in - (self.out_width - 1) / 2.0 / self.x_scale
        self.output_pixel_aspect = self.pixel_aspect_yx * scale
        # output -> input, x = x_offset + u / x_scale, y = v (cv2.WARP_INVERSE_MAP)
        self._inverse = np.array([[1.0 / self.x_scale, 0.0, self.x_offset],
                                  [0.0, 1.0, 0.0]], dtype=np.float64)

    @property
    def output_shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of :meth:`apply`'s result."""
        return self.height, self.out_width

    def to_output_x(self, x_in: float) -> float:
        """Output column coordinate of input sample coordinate ``x_in``."""
        return (x_in - self.x_offset) * self.x_scale

    def to_input_x(self, u: float) -> float:
        return self.x_offset + u / self.x_scale

    @property
    def window_centre(self) -> float:
        """The analog window's centre in output columns (the line's centre when the window
        is unknown): the ``cx`` for :func:`intrinsics`."""
        if self.window is None:
            return self.to_output_x((self.width - 1) / 2.0)
        return self.to_output_x(self.window[0] + self.window[1] / 2.0)

    def apply(self, image: np.ndarray) -> np.ndarray:
        """Resample a ``(height, width)`` or ``(height, width, 3)`` uint8 / float32 image to
        ``(height, out_width[, 3])`` (``"none"``: returned as is, not copied)."""
        if image.shape[:2] != (self.height, self.width):
            raise ValueError(f"image {image.shape[:2]} is not ({self.height}, {self.width})")
        if self.method == "none":
            return image
        return cv2.warpAffine(image, self._inverse, (self.out_width, self.height),
                              flags=self.interpolation | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)

    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The same resampling as ``cv2.remap`` maps: float32 ``(map_x, map_y)``, each
        ``(height, out_width)``, e.g. to chain with an undistortion map (``cv2.convertMaps``
        to CV_16SC2 before use per frame)."""
        u = np.arange(self.out_width, dtype=np.float64)
        row_x = (self.x_offset + u / self.x_scale).astype(np.float32)
        map_x = np.ascontiguousarray(np.broadcast_to(row_x, (self.height, self.out_width)))
        map_y = np.ascontiguousarray(np.broadcast_to(
            np.arange(self.height, dtype=np.float32)[:, None], (self.height, self.out_width)))
        return map_x, map_y


def intrinsics(focal_length_mm: float, sensor_height_mm: float, lines: int, image_width: int,
               image_height: int, pixel_aspect_yx: Fraction | float,
               window_centre_px: float | None, field: str | None = None,
               ) -> tuple[float, float, float, float]:
    """Pinhole ``(fx, fy, cx, cy)`` [px] of an image from a sensor ``sensor_height_mm`` tall
    whose ``lines`` lines are the image's rows (576 for a frame, 288 for one field).

    ``fy = f * lines / sensor_height``; ``fx = fy * pixel_aspect_yx``, the y / x of the image's
    own pixels (V4L2's figure for a frame or a bobbed field; **twice** it for a raw field, whose
    rows are two lines apart). ``cx = window_centre_px`` (the analog window's centre in image
    columns; None: ``(image_width - 1) / 2``). ``cy = (image_height - 1) / 2`` for a frame; a
    raw field (``field`` = "top" / "bottom") has its rows at frame rows ``2 i`` / ``2 i + 1``,
    so the frame centre falls at field row ``(image_height - 1) / 2 + 0.25`` (top) or ``- 0.25``
    (bottom)."""
    fy = focal_length_mm * lines / sensor_height_mm
    fx = fy * float(pixel_aspect_yx)
    cx = (image_width - 1) / 2.0 if window_centre_px is None else float(window_centre_px)
    cy = (image_height - 1) / 2.0
    if field == "top":
        cy += 0.25
    elif field == "bottom":
        cy -= 0.25
    elif field is not None:
        raise ValueError(f"field is None, 'top' or 'bottom', got {field!r}")
    return fx, fy, cx, cy


def camera_matrices(fx: float, fy: float, cx: float, cy: float,
                    d: tuple[float, ...] | list[float] = (),
                    ) -> tuple[list[float], list[float], list[float], list[float]]:
    """sensor_msgs/CameraInfo fields for a monocular plumb_bob camera: ``K`` (3x3 row-major,
    9), ``D`` = ``(k1, k2, p1, p2, k3)`` (5, missing ones 0), ``R`` (identity, 9), ``P`` (3x4
    row-major, 12, ``[K | 0]``)."""
    if len(d) > 5:
        raise ValueError(f"plumb_bob has 5 coefficients, got {len(d)}")
    k = [float(fx), 0.0, float(cx), 0.0, float(fy), float(cy), 0.0, 0.0, 1.0]
    dist = [float(c) for c in d] + [0.0] * (5 - len(d))
    r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = [float(fx), 0.0, float(cx), 0.0, 0.0, float(fy), float(cy), 0.0, 0.0, 0.0, 1.0, 0.0]
    return k, dist, r, p
