"""The camera twin's fast renderer and compiled passes against the references they replace.

The column renderer (:mod:`sims.video.column_render`) must give the image of
:meth:`sims.video.camera.CameraModel.render` (the fan-of-rays renderer) on the same poses,
within a fraction of a grey level nearly everywhere, for both fields, in colour and as luma,
facing every wall of the room and its boxes; the compiled CCD traits
(:mod:`sims.video.exposure_kernel`) and the YUYV packing (:mod:`sims.video.pack_kernel`) must
give what their numpy versions give.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.video.standards import PAL, scheme_for
from sims.scenario import security_scenario
from sims.video import camera as camera_mod
from sims.video import exposure_kernel, fastpath, render_kernels
from sims.video.camera import CameraModel, Lens, SensorTraits, apply_traits, atlas_for
from sims.video.column_render import ColumnRenderer, applies_to
from sims.video.grabber_twin import CameraProducer, CameraSpec, luma
from sims.video.scene import default_appearance
from sims.world import Pose2D, default_world

WORLD = default_world()
APPEARANCE = default_appearance(WORLD)
GREY_LEVEL = 1.0 / 219.0          # one studio-range code of luma


def camera(yaw_deg: float = 0.0, height_m: float = 0.35) -> CameraModel:
    return CameraModel(mount=Pose2D.from_degrees(0.15, 0.06, yaw_deg), height_m=height_m)


@pytest.mark.parametrize("t", [0.0, 3.0, 11.0, 17.5, 26.0, 40.0])
@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_the_column_renderer_gives_the_reference_image(t, yaw_deg):
    cam = camera(yaw_deg)
    atlas = atlas_for(WORLD, APPEARANCE)
    colour = ColumnRenderer(cam, atlas, colour=True)
    mono = ColumnRenderer(cam, atlas, colour=False)
    pose = WORLD.sensor_pose(cam.mount, t)
    edges = occlusion_edge_columns(cam, pose)
    for rows in (slice(0, None, 2), slice(1, None, 2), None):
        reference = cam.render(WORLD, APPEARANCE, t, rows=rows)
        ours = colour.render(WORLD, pose, APPEARANCE.lights(t), rows)
        assert ours.shape == reference.shape and ours.dtype == np.float32
        check_agreement(np.abs(ours - reference).max(axis=-1), edges)
        grey = mono.render(WORLD, pose, APPEARANCE.lights(t), rows)
        assert grey.shape == reference.shape[:2]
        check_agreement(np.abs(grey - luma(reference)), edges)


def occlusion_edge_columns(cam: CameraModel, pose: Pose2D) -> set[int]:
    """The site columns an occlusion edge crosses: the rays through their left and right
    borders meet different walls."""
    cols = cam.sensor.sites_h
    cx, _ = cam.principal_point
    border = (np.arange(cols + 1) - 0.5 - cx) / cam.fx
    _, seg = WORLD.raycast_hits(pose, np.arctan2(-border, 1.0), math.inf)
    return set(np.flatnonzero(seg[1:] != seg[:-1]).tolist())


def check_agreement(error: np.ndarray, edges: set[int]) -> None:
    """Rounding only (under a tenth of a grey level) but in columns at most three from an
    occlusion edge (there the reference interpolates range and texture between rays on two
    sides of the edge, or shows the other wall) and on the wall's top and bottom rows (a site
    within a ray's interpolation error of the floor or the ceiling)."""
    bad = error > 2 * GREY_LEVEL
    columns = np.flatnonzero(bad.sum(axis=0) > 2)          # more than a top and bottom row
    near_edges = {c + d for c in edges for d in range(-3, 4)}
    assert set(columns.tolist()) <= near_edges
    assert np.mean(bad) < 0.004
    assert np.quantile(np.delete(error, columns, axis=1), 0.99) < 0.1 * GREY_LEVEL


def test_the_column_renderer_sees_the_ceiling_and_the_floor_where_no_wall_is():
    # a high camera close to a wall looking along it: floor, wall and ceiling in one view
    cam = CameraModel(mount=Pose2D.from_degrees(0.4, 0.3, 10.0), height_m=2.0)
    atlas = atlas_for(WORLD, APPEARANCE)
    ours = ColumnRenderer(cam, atlas).render(WORLD, WORLD.sensor_pose(cam.mount, 0.0), 1.0)
    reference = cam.render(WORLD, APPEARANCE, 0.0)
    check_agreement(np.abs(ours - reference).max(axis=-1),
                    occlusion_edge_columns(cam, WORLD.sensor_pose(cam.mount, 0.0)))


def test_only_a_level_undistorted_camera_renders_by_columns():
    assert applies_to(camera())
    assert not applies_to(dataclasses.replace(camera(), pitch_rad=0.1))
    assert not applies_to(dataclasses.replace(camera(), lens=Lens(k1=-0.05)))
    with pytest.raises(ValueError, match="level camera"):
        ColumnRenderer(dataclasses.replace(camera(), pitch_rad=0.1),
                       atlas_for(WORLD, APPEARANCE))


@pytest.mark.parametrize("colour", [True, False])
def test_a_twin_frame_with_movers_matches_the_reference_rendering(colour):
    # the producer's whole frame (both fields, the scenario's people, traits) with the column
    # renderer against the same producer rendering by the reference
    world = default_world(scenario=security_scenario())
    spec = CameraSpec(mount=(0.15, 0.06, 0.0), height_m=0.35, colour=colour, snr_db=None)
    fast = CameraProducer(spec, world, seed=2)
    slow = CameraProducer(spec, world, seed=2, reference_rendering=True)
    for t in (4.0, 9.0, 33.0):
        a = fast.sites(t, t + PAL.field_s)
        b = slow.sites(t, t + PAL.field_s)
        assert a.shape == b.shape
        error = np.abs(a - b) if a.ndim == 2 else np.abs(a - b).max(axis=-1)
        assert np.mean(error > 2 * GREY_LEVEL) < 0.002
        assert fast.painted == slow.painted


@pytest.mark.parametrize("shape", [(576, 604, 3), (288, 604), (3, 5, 3)])
@pytest.mark.parametrize("traits", [
    SensorTraits(),
    SensorTraits(snr_db=40.0, prnu=0.02, defects=7, smear=True, seed=3),
    SensorTraits(prnu=0.05, smear=True, smear_fraction=0.1, seed=1),
])
def test_the_compiled_traits_equal_the_numpy_ones(monkeypatch, shape, traits):
    rng = np.random.default_rng(5)
    image = (rng.random(shape) * 1.6).astype(np.float32)      # a third of it saturated
    compiled = apply_traits(image, traits, np.random.default_rng(9))
    monkeypatch.setattr(exposure_kernel, "kernel", lambda: None)
    plain = apply_traits(image, traits, np.random.default_rng(9))
    np.testing.assert_allclose(compiled, plain, rtol=2e-6, atol=2e-6)
    # and on a field: the fixed patterns taken from the field's rows
    if shape[0] == 576:
        sensor = camera_mod.SensorGeometry()
        field = image[1::2]
        monkeypatch.undo()
        a = apply_traits(field, traits, np.random.default_rng(9), rows=slice(1, None, 2),
                         sensor=sensor)
        monkeypatch.setattr(exposure_kernel, "kernel", lambda: None)
        b = apply_traits(field, traits, np.random.default_rng(9), rows=slice(1, None, 2),
                         sensor=sensor)
        np.testing.assert_allclose(a, b, rtol=2e-6, atol=2e-6)


@pytest.mark.parametrize("sampling", ["bt601", "square"])
def test_sampling_and_packing_in_one_pass_equal_the_two_steps(sampling):
    scheme = scheme_for(PAL, sampling)
    rng = np.random.default_rng(1)
    sites = (rng.random((40, 604, 3)) * 1.3 - 0.1).astype(np.float32)   # some out of range
    two_steps = fastpath.rgb_to_yuyv(fastpath.sample_sites(sites, PAL, scheme))
    one_pass = fastpath.sites_to_yuyv(sites, PAL, scheme)
    assert one_pass.shape == two_steps.shape
    # the same codes but for a rare tie rounded the other way (float sums in another order)
    difference = np.abs(one_pass.astype(int) - two_steps)
    assert difference.max() <= 1 and np.mean(difference > 0) < 1e-4
    grey = sites[..., 1]
    np.testing.assert_array_equal(fastpath.sites_to_grey(grey, PAL, scheme),
                                  fastpath.quantise_y(fastpath.sample_sites(grey, PAL, scheme)))


def test_the_twin_renders_by_columns_only_where_they_apply():
    # the renderer's speed is measured in bench/camera_render.py, never here; this checks the
    # twin takes the column path for the built-in robot's cameras and the reference for others
    world = default_world()
    level = CameraProducer(CameraSpec(mount=(0.15, 0.06, 0.0)), world)
    pitched = CameraProducer(CameraSpec(pitch_rad=-math.radians(10)), world)
    fixed = CameraProducer(CameraSpec(fixed=True), world)
    assert level._renderer() is not None
    assert pitched._renderer() is None and fixed._renderer() is None


def test_the_numpy_wall_columns_give_the_compiled_image(monkeypatch):
    # where numba cannot compile, the renderer loops over the columns in numpy: same image
    cam = camera(30.0)
    atlas = atlas_for(WORLD, APPEARANCE)
    pose = WORLD.sensor_pose(cam.mount, 7.0)
    compiled = ColumnRenderer(cam, atlas).render(WORLD, pose, 1.0, slice(1, None, 2))
    monkeypatch.setattr(render_kernels, "kernel", lambda: None)
    plain = ColumnRenderer(cam, atlas, colour=True)
    assert plain._kernel is None
    np.testing.assert_array_equal(plain.render(WORLD, pose, 1.0, slice(1, None, 2)), compiled)
