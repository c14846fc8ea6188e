"""The colour camera's traits and packing in one sweep give the codes the two steps give."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.camera_render import FORMATS, camera_specs
from percept.config import load_default
from sims.twins import build_world
from sims.video import pack_kernel
from sims.video.grabber_twin import CameraProducer


@pytest.mark.parametrize("fourcc", ["YUYV", "UYVY"])
def test_fused_sensor_and_packing_match_the_two_steps(monkeypatch, fourcc):
    if pack_kernel.sensor_kernel() is None:
        pytest.skip("numba cannot compile here: the two steps are what runs")
    spec, _ = camera_specs()["camera_left"]     # colour: PRNU, defects, smear, read noise
    assert spec.colour
    world = build_world(load_default().sim)
    fused, two_step = CameraProducer(spec, world, seed=3), CameraProducer(spec, world, seed=3)
    fmt = dataclasses.replace(FORMATS["YUYV"], fourcc=fourcc)
    compiled = pack_kernel.sensor_kernel
    # 30.4 s: the person crosses the room, the lights dim (the scenario's busy moment)
    for frame, t in enumerate((30.4, 30.44, 31.0)):
        got = fused.fields(frame, t, t + 0.02, fmt)
        monkeypatch.setattr(pack_kernel, "sensor_kernel", lambda: None)
        want = two_step.fields(frame, t, t + 0.02, fmt)
        monkeypatch.setattr(pack_kernel, "sensor_kernel", compiled)
        for a, b in zip(got, want, strict=True):
            assert a.dtype == b.dtype == np.uint8 and a.shape == b.shape
            assert np.array_equal(a, b)
