"""The security camera (chapter 8.7): intruders from time-difference images of a fixed camera.

A fixed camera looks at a room. Each new frame is differenced against the background (a slowly
updated time average of earlier frames; with ``learning_rate = 1`` it is the previous frame,
the chapter's plain difference of successive images), the changed pixels are cleaned up by
morphology and grouped into connected regions, and a region at least ``min_area_px`` large
raises the alarm: intruders, not mice.

The chapter admits that switching the lights off changes every pixel and raises a false alarm.
Here the illumination is modelled as a global gain: ``image ~ gain * background``, with the
gain estimated robustly per frame as the median of the ratios ``image / background`` over a
sparse grid of pixels (an intruder covering less than half of the image cannot move the
median, and the pixels that changed in the previous frame are left out). The difference is then
taken against ``gain * background``, with a threshold that scales with it::

    changed  <=>  |image - g B| > rel_threshold * g B + max(noise_sigmas * sigma, min_contrast)

where ``sigma`` is the robust (MAD) spread of the residuals on the same grid, so a dim, noisy
scene gets a correspondingly higher threshold. The background is kept at the illumination of the
first frame (``B <- B + rate (image / g - B)`` where nothing changed), so a slow light drift
and a sudden switch are both absorbed by ``g``, while a person standing still stays changed.

Images: (rows, cols) grey or (rows, cols, 3) RGB; uint8 (255 = white), uint16 (65535) or float
(1.0 = white); the detector works on grey levels (luma) in float32, optionally on the image
area-averaged ``downscale`` times (areas and boxes are still reported in input pixels).
Bounding boxes are ``(x, y, w, h)`` in pixels: column and row of the top-left pixel, width and
height (OpenCV's convention). Pure numpy / OpenCV, no I/O; :class:`IntruderDetector` holds the
background as its only state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "Detection",
    "IntruderDetector",
    "Region",
    "change_mask",
    "expected_area_px",
    "global_gain",
    "regions",
    "robust_sigma",
    "to_grey",
]


@dataclass(frozen=True)
class Region:
    """A connected region of changed pixels: ``area_px`` and ``bbox`` (x, y, w, h)."""

    area_px: int
    bbox: tuple[int, int, int, int]


@dataclass(frozen=True)
class Detection:
    """One frame's verdict: ``alarm`` (some region reached the size threshold), the largest
    changed region's ``area_px`` and ``bbox`` (x, y, w, h; zeros when nothing changed), the
    total ``changed_px`` after morphology, and the illumination ``gain`` relative to the
    background (1.0 without normalisation)."""

    alarm: bool
    area_px: int
    bbox: tuple[int, int, int, int]
    gain: float
    changed_px: int = 0


def to_grey(image: np.ndarray) -> np.ndarray:
    """Grey level float32 (rows, cols), 1.0 = white, of a grey or RGB image (uint8, uint16
    or float); RGB in that order, weighted as luma (0.299 R + 0.587 G + 0.114 B)."""
    img = np.asarray(image)
    if img.ndim == 3:
        if img.shape[2] != 3:
            raise ValueError(f"colour images need 3 channels, got {img.shape}")
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    elif img.ndim == 2:
        grey = img
    else:
        raise ValueError(f"image must be (rows, cols) or (rows, cols, 3), got {img.shape}")
    scale = {np.dtype(np.uint8): 1.0 / 255.0, np.dtype(np.uint16): 1.0 / 65535.0}.get(
        img.dtype, 1.0)
    return np.multiply(grey, np.float32(scale), dtype=np.float32)


def global_gain(image: np.ndarray, background: np.ndarray, exclude: np.ndarray | None = None,
                step: int = 4, dark: float = 0.02, saturation: float = 0.98) -> float:
    """Robust global illumination gain of grey ``image`` against grey ``background``: the
    median of ``image / background`` over every ``step``-th pixel in both directions, leaving
    out background pixels darker than ``dark``, pixels at or above ``saturation`` in either
    image, and pixels where ``exclude`` (a mask, nonzero = leave out) is set. 1.0 when no pixel
    qualifies."""
    img = image[::step, ::step]
    bg = background[::step, ::step]
    ok = (bg > dark) & (bg < saturation) & (img < saturation)
    if exclude is not None:
        ok &= exclude[::step, ::step] == 0
    if not ok.any():
        return 1.0
    return float(np.median(img[ok] / bg[ok]))


def robust_sigma(values: np.ndarray) -> float:
    """The standard deviation of the bulk of ``values``: 1.4826 times the median absolute
    deviation from the median (a Gaussian's sigma; outliers do not count)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(v - np.median(v))))


def change_mask(image: np.ndarray, background: np.ndarray, gain: float,
                rel_threshold: float, abs_threshold: float,
                saturation: float = 0.98) -> np.ndarray:
    """uint8 mask (255 = changed) of ``|image - gain * background| > rel_threshold * gain *
    background + abs_threshold`` on grey images; where both the image and the expected value
    are at or above ``saturation`` nothing can be told and nothing counts as changed."""
    expected = np.multiply(background, np.float32(gain), dtype=np.float32)
    diff = cv2.absdiff(image, expected)
    limit = cv2.addWeighted(expected, rel_threshold, expected, 0.0, abs_threshold)
    mask = cv2.compare(diff, limit, cv2.CMP_GT)
    if saturation is not None and math.isfinite(saturation):
        both = cv2.bitwise_and(cv2.compare(image, saturation, cv2.CMP_GE),
                               cv2.compare(expected, saturation, cv2.CMP_GE))
        mask = cv2.bitwise_and(mask, cv2.bitwise_not(both))
    return mask


def _kernel(size_px: int) -> np.ndarray | None:
    return None if size_px <= 1 else cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                               (size_px, size_px))


def regions(mask: np.ndarray, open_px: int = 3, close_px: int = 7
            ) -> tuple[list[Region], np.ndarray]:
    """Connected regions (8-connected) of a changed-pixel ``mask`` after an opening with a
    disc of ``open_px`` (removes isolated noise pixels) and a closing with a disc of
    ``close_px`` (joins the fragments of one object), largest first; also the cleaned mask."""
    cleaned = mask
    k = _kernel(open_px)
    if k is not None:
        cleaned = cv2.morphologyEx(cleaned, cv2.MORPH_OPEN, k)
    k = _kernel(close_px)
    if k is not None:
        cleaned = cv2.morphologyEx(cleaned, cv2.MORPH_CLOSE, k)
    n, _, stats, _ = cv2.connectedComponentsWithStats(cleaned, connectivity=8)
    found = [Region(int(s[cv2.CC_STAT_AREA]),
                    (int(s[cv2.CC_STAT_LEFT]), int(s[cv2.CC_STAT_TOP]),
                     int(s[cv2.CC_STAT_WIDTH]), int(s[cv2.CC_STAT_HEIGHT])))
             for s in stats[1:n]]
    found.sort(key=lambda r: -r.area_px)
    return found, cleaned


def expected_area_px(width_m: float, height_m: float, distance_m: float, fx: float,
                     fy: float) -> float:
    """Image area [px^2] of a fronto-parallel ``width_m`` x ``height_m`` object at depth
    ``distance_m`` (the size cue of 8.8.1: a = fx fy A / Z^2): a guide for ``min_area_px``,
    e.g. half the area of a person at the far end of the room."""
    if not distance_m > 0:
        raise ValueError(f"distance must be > 0, got {distance_m}")
    return fx * fy * width_m * height_m / (distance_m * distance_m)


class IntruderDetector:
    """Stateful intruder detector for one fixed camera (see the module docstring).

    ``min_area_px``: the size threshold of a region that raises the alarm. ``rel_threshold``:
    the relative reflectance change that counts (0.15 = 15 %). ``noise_sigmas`` and
    ``min_contrast`` (grey levels, 1.0 = white) set the absolute part of the threshold.
    ``learning_rate``: the background's update weight per frame where nothing changed.
    ``normalise_illumination=False`` gives the chapter's detector: gain fixed at 1 and a fixed
    threshold ``rel_threshold * B + min_contrast`` (the noise estimate needs the normalised
    residuals: on raw differences a global change would inflate it).
    ``open_px``, ``close_px``: morphology (see :func:`regions`, in pixels of the working
    image); ``sample_step``: the grid of the gain and noise estimates; ``downscale``: work on
    the image area-averaged by this factor (less noise, a quarter of the work at 2).
    ``absorb_frames``: a changed pixel that has not moved for this many frames is taken into
    the background (0: never; a person standing that long stops the alarm).
    """

    def __init__(self, min_area_px: float, rel_threshold: float = 0.15,
                 noise_sigmas: float = 4.0, min_contrast: float = 0.02,
                 learning_rate: float = 0.05, normalise_illumination: bool = True,
                 open_px: int = 3, close_px: int = 7, sample_step: int = 4,
                 dark: float = 0.02, saturation: float = 0.98, downscale: int = 1,
                 absorb_frames: int = 250) -> None:
        if not min_area_px > 0:
            raise ValueError(f"min_area_px must be > 0, got {min_area_px}")
        if not 0.0 < learning_rate <= 1.0:
            raise ValueError(f"learning_rate must be in (0, 1], got {learning_rate}")
        self.min_area_px = float(min_area_px)
        self.rel_threshold = float(rel_threshold)
        self.noise_sigmas = float(noise_sigmas)
        self.min_contrast = float(min_contrast)
        self.learning_rate = float(learning_rate)
        self.normalise_illumination = bool(normalise_illumination)
        self.open_px = int(open_px)
        self.close_px = int(close_px)
        self.sample_step = max(int(sample_step), 1)
        self.dark = float(dark)
        self.saturation = float(saturation)
        self.downscale = max(int(downscale), 1)
        self.absorb_frames = max(0, int(absorb_frames))
        self._still: np.ndarray | None = None
        self._previous: np.ndarray | None = None
        self.background: np.ndarray | None = None
        self._changed: np.ndarray | None = None
        self._grow = _kernel(max(self.close_px, 3))

    def reset(self) -> None:
        """Forget the background: the next frame becomes it."""
        self.background = None
        self._changed = None

    def update(self, image: np.ndarray) -> Detection:
        """Process one frame: the detection, then the background update. The first frame
        (after construction or :meth:`reset`) becomes the background and raises no alarm."""
        grey = to_grey(image)
        f = self.downscale
        if f > 1:
            grey = cv2.resize(grey, (grey.shape[1] // f, grey.shape[0] // f),
                              interpolation=cv2.INTER_AREA)
        if self.background is None or self.background.shape != grey.shape:
            self.background = grey.copy()
            self._changed = np.zeros(grey.shape, np.uint8)
            self._still = np.zeros(grey.shape, np.uint16)
            self._previous = None
            return Detection(False, 0, (0, 0, 0, 0), 1.0, 0)
        bg = self.background
        gain = (global_gain(grey, bg, self._changed, self.sample_step, self.dark,
                            self.saturation)
                if self.normalise_illumination else 1.0)
        abs_threshold = self.min_contrast
        if self.normalise_illumination:
            s = self.sample_step
            sigma = robust_sigma(grey[::s, ::s] - np.float32(gain) * bg[::s, ::s])
            abs_threshold = max(self.noise_sigmas * sigma, self.min_contrast)
        mask = change_mask(grey, bg, gain, self.rel_threshold, abs_threshold, self.saturation)
        found, cleaned = regions(mask, self.open_px, self.close_px)
        if f > 1:
            found = [Region(r.area_px * f * f, (r.bbox[0] * f, r.bbox[1] * f, r.bbox[2] * f,
                                                r.bbox[3] * f)) for r in found]
        # A change that stays put for absorb_frames (a moved chair, a lamp on) becomes the
        # background: only a change that keeps moving or is new raises the alarm for long.
        if self.absorb_frames:
            previous = self._previous if self._previous is not None else grey
            still = (mask > 0) & (np.abs(grey - previous) <= abs_threshold)
            self._still = np.where(still, self._still + 1, 0).astype(np.uint16)
            settled = self._still >= self.absorb_frames
            if settled.any() and gain > 0:
                bg[settled] = grey[settled] / np.float32(gain)
                self._still[settled] = 0
            self._previous = grey
        # Background: learn where nothing changed (nor next to a change), at gain 1.
        self._changed = cv2.dilate(cv2.bitwise_or(mask, cleaned), self._grow)
        if gain > 0:
            cv2.accumulateWeighted(np.multiply(grey, np.float32(1.0 / gain), dtype=np.float32),
                                   bg, self.learning_rate, mask=cv2.bitwise_not(self._changed))
        changed_px = int(cv2.countNonZero(cleaned)) * f * f
        if not found:
            return Detection(False, 0, (0, 0, 0, 0), gain, changed_px)
        top = found[0]
        return Detection(top.area_px >= self.min_area_px, top.area_px, top.bbox, gain,
                         changed_px)
