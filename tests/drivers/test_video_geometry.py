"""Square-pixel resampling and intrinsics on a synthetic BT.601 capture of a circle."""

from __future__ import annotations

from fractions import Fraction

import cv2
import numpy as np
import pytest

from drivers.video.geometry import SquarePixelResampler, camera_matrices, intrinsics
from drivers.video.standards import BT601, PAL, active_window, pixel_aspect

ASPECT = pixel_aspect(PAL, BT601)            # 54/59 (y / x)
WINDOW = active_window(PAL, BT601)           # (9.0, 702.0): centre 360.0
F_MM, SENSOR_H_MM, LINES = 6.0, 4.8, 576
FY = F_MM * LINES / SENSOR_H_MM              # 720 px
FX_NATIVE = FY * float(ASPECT)               # a BT.601 sample is wide: fx < fy
CX_NATIVE, CY = WINDOW[0] + WINDOW[1] / 2, (LINES - 1) / 2
POINT = np.array([0.10, -0.05, 2.0])         # disc centre in the camera frame [m]
DISC_RADIUS_M = 0.25                         # fronto-parallel disc: an exact ellipse


def bt601_capture(supersample: int = 4) -> np.ndarray:
    """A 720 x 576 float32 frame of a white disc on black, as a BT.601 grabber samples it:
    squeezed horizontally by 54/59, anti-aliased by box-filtered supersampling."""
    x0 = FX_NATIVE * POINT[0] / POINT[2] + CX_NATIVE
    y0 = FY * POINT[1] / POINT[2] + CY
    ax = FX_NATIVE * DISC_RADIUS_M / POINT[2]      # semi-axes [samples], [rows]
    ay = FY * DISC_RADIUS_M / POINT[2]
    image = np.zeros((576, 720), np.float32)
    r0, r1 = int(y0 - ay) - 2, int(y0 + ay) + 3
    c0, c1 = int(x0 - ax) - 2, int(x0 + ax) + 3
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    rows = (np.arange(r0, r1)[:, None] + offsets[None, :]).reshape(-1)
    cols = (np.arange(c0, c1)[:, None] + offsets[None, :]).reshape(-1)
    inside = ((cols[None, :] - x0) / ax) ** 2 + ((rows[:, None] - y0) / ay) ** 2 <= 1.0
    coverage = inside.reshape(r1 - r0, supersample, c1 - c0, supersample).mean(axis=(1, 3))
    image[r0:r1, c0:c1] = coverage
    return image


def moments(image: np.ndarray) -> tuple[float, float, float]:
    """Centroid (x, y) and aspect sqrt(mu20 / mu02) (horizontal over vertical extent)."""
    img = image.astype(np.float64)
    if img.ndim == 3:
        img = img[:, :, 0]
    ys, xs = np.indices(img.shape)
    m = img.sum()
    cx, cy = (img * xs).sum() / m, (img * ys).sum() / m
    mu20 = (img * (xs - cx) ** 2).sum() / m
    mu02 = (img * (ys - cy) ** 2).sum() / m
    return cx, cy, float(np.sqrt(mu20 / mu02))


@pytest.fixture(scope="module")
def capture() -> np.ndarray:
    return bt601_capture()


def test_native_capture_is_squeezed(capture: np.ndarray) -> None:
    _, _, aspect = moments(capture)
    assert aspect == pytest.approx(float(ASPECT), rel=2e-3)


@pytest.mark.parametrize("method", ["crop702", "stretch", "crop704"])
def test_resampled_circle_is_round(capture: np.ndarray, method: str) -> None:
    resampler = SquarePixelResampler(720, 576, ASPECT, WINDOW, method)
    out = resampler.apply(capture)
    assert out.shape == (576, 768) and out.dtype == np.float32
    _, _, aspect = moments(out)
    assert aspect == pytest.approx(1.0, abs=5e-3)
    assert aspect == pytest.approx(float(resampler.output_pixel_aspect), abs=1e-3)


def test_crop702_and_stretch_give_exactly_square_pixels() -> None:
    for method in ("crop702", "stretch"):
        r = SquarePixelResampler(720, 576, ASPECT, WINDOW, method)
        assert r.output_pixel_aspect == 1
        assert r.x_scale == pytest.approx(59 / 54)
    r704 = SquarePixelResampler(720, 576, ASPECT, WINDOW, "crop704")
    assert r704.output_pixel_aspect == Fraction(648, 649)
    assert r704.to_output_x(359.5 - 352) == pytest.approx(-0.5)     # 704 centred -> 768
    assert r704.to_output_x(359.5 + 352) == pytest.approx(767.5)


def test_crop702_maps_the_analog_window_onto_the_output() -> None:
    r767 = SquarePixelResampler(720, 576, ASPECT, WINDOW, "crop702", out_width=767)
    assert r767.to_output_x(WINDOW[0]) == pytest.approx(-0.5)
    assert r767.to_output_x(WINDOW[0] + WINDOW[1]) == pytest.approx(766.5)
    r768 = SquarePixelResampler(720, 576, ASPECT, WINDOW, "crop702")
    assert r768.window_centre == pytest.approx(383.5)
    assert r768.to_input_x(0) == pytest.approx(r768.x_offset)
    assert r768.to_input_x(r768.to_output_x(123.4)) == pytest.approx(123.4)
    with pytest.raises(ValueError):
        SquarePixelResampler(720, 576, ASPECT, None, "crop702")


def test_naive_720_to_768_stretch_is_2_4_percent_narrow(capture: np.ndarray) -> None:
    naive = cv2.resize(capture, (768, 576), interpolation=cv2.INTER_LINEAR)
    _, _, aspect = moments(naive)
    assert 1 - aspect == pytest.approx(0.024, abs=2e-3)


def test_uint8_grey_and_bgr(capture: np.ndarray) -> None:
    grey = np.round(capture * 200 + 16).astype(np.uint8)
    bgr = np.stack([grey, grey, grey], axis=2)
    r = SquarePixelResampler(720, 576, ASPECT, WINDOW, "crop702")
    out_grey, out_bgr = r.apply(grey), r.apply(bgr)
    assert out_grey.shape == (576, 768) and out_bgr.shape == (576, 768, 3)
    assert out_grey.dtype == out_bgr.dtype == np.uint8
    np.testing.assert_array_equal(out_bgr[:, :, 1], out_grey)
    _, _, aspect = moments(out_grey.astype(np.float32) - 16)
    assert aspect == pytest.approx(1.0, abs=5e-3)
    map_x, map_y = r.maps()
    via_remap = cv2.remap(grey, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    assert np.abs(via_remap.astype(int) - out_grey).max() <= 2
    with pytest.raises(ValueError):
        r.apply(grey[:, :700])


def test_none_is_the_identity_with_anisotropic_intrinsics(capture: np.ndarray) -> None:
    r = SquarePixelResampler(720, 576, ASPECT, WINDOW, "none")
    assert r.apply(capture) is capture and r.output_pixel_aspect == ASPECT
    fx, fy, cx, cy = intrinsics(F_MM, SENSOR_H_MM, LINES, 720, 576, r.output_pixel_aspect,
                                r.window_centre)
    assert fx < fy and fx == pytest.approx(fy * 54 / 59)
    assert (cx, cy) == (360.0, 287.5)


def project(k: list[float], point: np.ndarray) -> tuple[float, float]:
    kmat = np.array(k).reshape(3, 3)
    uvw = kmat @ point
    return uvw[0] / uvw[2], uvw[1] / uvw[2]


@pytest.mark.parametrize("method", ["none", "crop702", "stretch", "crop704"])
def test_published_k_projects_onto_the_circle(capture: np.ndarray, method: str) -> None:
    r = SquarePixelResampler(720, 576, ASPECT, WINDOW, method)
    out = r.apply(capture)
    fx, fy, cx, cy = intrinsics(F_MM, SENSOR_H_MM, LINES, r.out_width, 576,
                                r.output_pixel_aspect, r.window_centre)
    if method in ("crop702", "stretch"):
        assert fx == pytest.approx(fy)
    k, d, rect, p = camera_matrices(fx, fy, cx, cy, (0.0, 0.0, 0.0, 0.0, 0.0))
    u, v = project(k, POINT)
    mx, my, _ = moments(out)
    assert (u, v) == (pytest.approx(mx, abs=0.05), pytest.approx(my, abs=0.05))
    # the disc's vertical radius in the image is fy * radius / Z (= 90 rows)
    assert fy * DISC_RADIUS_M / POINT[2] == pytest.approx(90.0)


def test_single_field_halves_fy_and_moves_cy(capture: np.ndarray) -> None:
    frame = intrinsics(F_MM, SENSOR_H_MM, LINES, 720, 576, ASPECT, CX_NATIVE)
    field_aspect = 2 * ASPECT       # a field row is two frame lines tall
    for parity, rows, shift in (("top", slice(0, None, 2), 0.25),
                                ("bottom", slice(1, None, 2), -0.25)):
        fx, fy, cx, cy = intrinsics(F_MM, SENSOR_H_MM, 288, 720, 288, field_aspect, CX_NATIVE,
                                    field=parity)
        assert fy == pytest.approx(frame[1] / 2) and fx == pytest.approx(frame[0])
        assert cy == pytest.approx(143.5 + shift)
        k, _, _, _ = camera_matrices(fx, fy, cx, cy)
        u, v = project(k, POINT)
        mx, my, _ = moments(capture[rows])
        assert (u, v) == (pytest.approx(mx, abs=0.05), pytest.approx(my, abs=0.05))
    with pytest.raises(ValueError):
        intrinsics(F_MM, SENSOR_H_MM, 288, 720, 288, field_aspect, None, field="left")


def test_camera_matrices_layout() -> None:
    k, d, r, p = camera_matrices(700.0, 720.0, 383.5, 287.5, (0.1, -0.02))
    assert k == [700.0, 0.0, 383.5, 0.0, 720.0, 287.5, 0.0, 0.0, 1.0]
    assert d == [0.1, -0.02, 0.0, 0.0, 0.0]
    assert r == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert p == [700.0, 0.0, 383.5, 0.0, 0.0, 720.0, 287.5, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert len(k) == 9 and len(d) == 5 and len(r) == 9 and len(p) == 12
    with pytest.raises(ValueError):
        camera_matrices(1, 1, 0, 0, (0,) * 6)
