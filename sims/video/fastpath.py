"""The camera's image straight to grabber samples, without a composite signal. No I/O.

The twin's fast mode and the tests' reference for :mod:`sims.video.composite` +
:mod:`sims.video.digitizer`. The CCD reads site ``j`` of a line (``sites_h`` sites across the
52 us active line) during ``[active_start_s + j * active_s / sites_h, .. + (j + 1) * ..)``
after 0H and holds it (design: the photo-site staircase). :func:`sample_sites` takes the held
value at the ideal instants of a line-locked grabber, ``scheme.sample_time(k)`` after 0H; no
camera low-pass, no noise, no jitter. Samples outside the active line are black (0.0). Because
a site is wider than a sample (11.6 MHz site clock against 13.5 / 14.75 MHz), some sites are
sampled twice and others once: the requantisation of chapter 8.5.3.

Values: relative luma / linear RGB, 1.0 = white = +700 mV. Codes: BT.601 studio range,
Y = 16 + 219 v, Cb = 128 + 224 (B - Y) / 1.772, Cr = 128 + 224 (R - Y) / 1.402, rounded to nearest
and saturated to 0..255; R'G'B' = RGB (gamma-free, the design's decision), Y from the BT.601
weights 0.299 / 0.587 / 0.114.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from drivers.video.standards import SamplingScheme, VideoStandard
from sims.video import pack_kernel

__all__ = ["quantise_y", "rgb_to_grey", "rgb_to_yuyv", "sample_sites", "site_index_map",
           "sites_to_grey", "sites_to_yuyv"]

KR, KG, KB = 0.299, 0.587, 0.114

# Rows: Y, Cb, Cr codes (before rounding) as an affine map of R, G, B (cv2.transform, 3 x 4).
_YCC = np.array([
    [219.0 * KR, 219.0 * KG, 219.0 * KB, 16.0],
    [-224.0 * KR / 1.772, -224.0 * KG / 1.772, 224.0 * (1.0 - KB) / 1.772, 128.0],
    [224.0 * (1.0 - KR) / 1.402, -224.0 * KG / 1.402, -224.0 * KB / 1.402, 128.0],
], dtype=np.float32)


@lru_cache(maxsize=32)
def site_index_map(sites_h: int, standard: VideoStandard,
                   scheme: SamplingScheme) -> tuple[np.ndarray, int, int]:
    """The photo site each active sample of a line lands in: ``(index, first, stop)``, where
    ``index`` (int64, ``(active_samples,)``) is the site of sample ``k`` (clipped to the
    sensor) and samples ``first <= k < stop`` are the ones inside the active line (the others
    are blanking). Cached per (sites_h, standard, scheme)."""
    if sites_h < 1:
        raise ValueError(f"sites_h must be >= 1, got {sites_h}")
    k = np.arange(scheme.active_samples, dtype=np.float64)
    t = scheme.first_sample_s + k / scheme.clock_hz - standard.active_start_s
    # 1e-9 of a site absorbs rounding where a sample instant falls on a site boundary.
    site = np.floor(t * (sites_h / standard.active_s) + 1e-9).astype(np.int64)
    inside = np.flatnonzero((site >= 0) & (site < sites_h))
    first, stop = (int(inside[0]), int(inside[-1]) + 1) if inside.size else (0, 0)
    index = np.clip(site, 0, sites_h - 1)
    index.setflags(write=False)
    return index, first, stop


def sample_sites(sites: np.ndarray, standard: VideoStandard,
                 scheme: SamplingScheme) -> np.ndarray:
    """Sample each line of photo sites at the grabber's ideal instants.

    ``sites``: float, ``(rows, sites_h)`` luma or ``(rows, sites_h, 3)`` linear RGB, one TV line
    per row. Returns float32 ``(rows, scheme.active_samples)`` (``[, 3]``): the held site
    value at each sample instant, 0.0 (black) outside the active line."""
    sites = np.asarray(sites)
    if sites.ndim not in (2, 3) or (sites.ndim == 3 and sites.shape[2] != 3):
        raise ValueError(f"sites must be (rows, sites_h) or (rows, sites_h, 3), got {sites.shape}")
    index, first, stop = site_index_map(sites.shape[1], standard, scheme)
    out = np.take(sites.astype(np.float32, copy=False), index, axis=1)
    out[:, :first] = 0.0
    out[:, stop:] = 0.0
    return out


def quantise_y(values: np.ndarray) -> np.ndarray:
    """Relative luma (1.0 = white) -> BT.601 studio-range codes ``16 + 219 v``, rounded to
    nearest, saturated to 0..255, uint8, same shape."""
    v = np.asarray(values, dtype=np.float32)
    flat = np.ascontiguousarray(v).reshape(-1, v.shape[-1] if v.ndim else 1)
    return cv2.addWeighted(flat, 219.0, flat, 0.0, 16.0, dtype=cv2.CV_8U).reshape(v.shape)


def _codes(v: np.ndarray, offset: float = 0.0) -> np.ndarray:
    """float32 ``v + offset`` -> uint8, rounded (to nearest) and saturated to 0..255."""
    return cv2.addWeighted(v, 1.0, v, 0.0, offset, dtype=cv2.CV_8U)


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (rows, width, 3), got {rgb.shape}")
    return np.ascontiguousarray(rgb, dtype=np.float32)


# A colour's R G B -> (Cb - 128, Cr - 128).
_CHROMA = np.ascontiguousarray(_YCC[1:, :3])


def rgb_to_yuyv(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB ``(rows, width, 3)`` in [0, 1] -> YUYV uint8 ``(rows, 2 * width)``:
    ``Y0 Cb Y1 Cr`` per pixel pair, Cb / Cr of the pair's mean colour. ``width`` must be
    even."""
    rgb = _check_rgb(rgb)
    rows, width = rgb.shape[:2]
    if width % 2:
        raise ValueError(f"YUYV needs an even width, got {width}")
    y = _codes(cv2.transform(rgb, _YCC[:1]).reshape(rows, width))
    pairs = cv2.addWeighted(rgb[:, 0::2], 0.5, rgb[:, 1::2], 0.5, 0.0)    # each pair's mean
    chroma = cv2.transform(pairs, _CHROMA).reshape(rows, width)          # Cb Cr Cb Cr ..
    return cv2.merge([y, _codes(chroma, 128.0)]).reshape(rows, 2 * width)


def rgb_to_grey(rgb: np.ndarray) -> np.ndarray:
    """Linear RGB ``(rows, width, 3)`` in [0, 1] -> the Y plane (``GREY``), uint8
    ``(rows, width)``, studio range."""
    rgb = _check_rgb(rgb)
    return _codes(cv2.transform(rgb, _YCC[:1]).reshape(rgb.shape[:2]))


_YCC_RO = _YCC.copy()
_YCC_RO.setflags(write=False)
YCC_CODES = _YCC_RO
"""The (3, 4) affine map from linear R, G, B to the Y, Cb, Cr codes before rounding
(read-only), for the compiled packers."""


def sites_to_grey(sites: np.ndarray, standard: VideoStandard,
                  scheme: SamplingScheme) -> np.ndarray:
    """``quantise_y(sample_sites(sites, ..))`` for luma sites (rows, sites_h): the sites
    quantised first, then sampled (the same codes: quantisation is per value, and blanking,
    black, is code 16), uint8 (rows, scheme.active_samples)."""
    index, first, stop = site_index_map(sites.shape[1], standard, scheme)
    out = np.take(quantise_y(sites), index, axis=1)
    out[:, :first] = 16
    out[:, stop:] = 16
    return out


def sites_to_yuyv(sites: np.ndarray, standard: VideoStandard,
                  scheme: SamplingScheme) -> np.ndarray:
    """``rgb_to_yuyv(sample_sites(sites, ..))`` for linear RGB sites (rows, sites_h, 3) in one
    compiled pass (:mod:`sims.video.pack_kernel`; the two numpy steps where numba cannot
    compile): uint8 (rows, 2 * scheme.active_samples)."""
    pack = pack_kernel.kernel()
    if pack is None or scheme.active_samples % 2:
        return rgb_to_yuyv(sample_sites(sites, standard, scheme))
    index, first, stop = site_index_map(sites.shape[1], standard, scheme)
    out = np.empty((sites.shape[0], 2 * scheme.active_samples), np.uint8)
    pack(out, np.ascontiguousarray(sites, dtype=np.float32), index, first, stop, _YCC_RO)
    return out
