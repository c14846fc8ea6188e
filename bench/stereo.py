"""Stereo figures: our matcher (processing.stereo.disparity: NCC of equation 8.2, dynamic
programming through the matching space with occlusions, left-right check) against OpenCV's
StereoBM and StereoSGBM on the same rectified pairs, in one run.

Scenes: the default world through two 768 x 576 square-site cameras (f = 720 px, 0.5 m above
the floor) a 0.12 m baseline apart (left camera at y = +B/2 on the robot, right at -B/2), at
three instants of the robot's loop; 50 dB sensor noise (the frame-grabber twin's default),
gamma-encoded 8-bit grey. The half-resolution pair is the same images averaged 2 x 2
(cv2.INTER_AREA), scored against a 384 x 288 camera of the same optics.

Ground truth: disparity f B / Z from CameraModel.depth. Scored pixels: true disparity within
the searched range, the left pixel's point visible in the right image (not occluded, not
beyond its border). Bad-pixel rates (|error| > 1 px, > 2 px) are over the scored pixels that
have an estimate; density is the share of scored pixels with one; "bad|miss" counts a
missing estimate as bad (> 1 px). Time: median wall-clock per pair over repeated, interleaved
runs (the StereoBM, StereoSGBM default and 3-way modes as OpenCV builds them: BM and 3-way use
OpenCV's threads, SGBM and HH one core); ours single-threaded and with workers=2.

Parameters: ours defaults (window 5, occlusion cost 0.5, edge margin 2); StereoBM block 15
(768) / 9 (384), texture threshold 10, uniqueness 10, speckle window 100 / range 2; StereoSGBM
block 5, P1 = 8 * 5^2, P2 = 32 * 5^2 (OpenCV's suggestion for one channel), uniqueness 10,
speckle window 100 / range 2, disp12MaxDiff 1; numDisparities = our max_disparity + 1.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np

from processing.stereo import disparity
from sims.video.camera import CameraModel, Lens, SensorGeometry, SensorTraits
from sims.video.scene import default_appearance
from sims.world import Pose2D, default_world

BASELINE_M = 0.12
HEIGHT_M = 0.5
INSTANTS_S = (0.0, 10.0, 20.0)
# (label, sensor, max disparity [px], StereoBM block)
RESOLUTIONS = (("768 x 576", SensorGeometry(768, 576, 6.4, 4.8), 79, 15),
               ("384 x 288", SensorGeometry(384, 288, 6.4, 4.8), 47, 9))
REPEATS = 5


def _camera(sensor: SensorGeometry, side: float, seed: int) -> CameraModel:
    return CameraModel(sensor=sensor, lens=Lens(6.0), height_m=HEIGHT_M,
                       mount=Pose2D(0.0, side * BASELINE_M / 2, 0.0),
                       sensor_traits=SensorTraits(snr_db=50.0, seed=seed))


def _grey8(rgb: np.ndarray) -> np.ndarray:
    luma = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.rint(255.0 * np.clip(luma, 0.0, 1.0) ** (1 / 2.2)).astype(np.uint8)


def _truth(sensor: SensorGeometry, world, look, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(true disparity, left pixel visible in the right image) for cameras on ``sensor``."""
    cam_l, cam_r = _camera(sensor, 1.0, 1), _camera(sensor, -1.0, 2)
    truth = cam_l.fx * BASELINE_M / cam_l.depth(world, look, t)
    truth_r = cam_r.fx * BASELINE_M / cam_r.depth(world, look, t)
    x_r = np.arange(sensor.sites_h)[None, :] - truth
    xi = np.clip(np.nan_to_num(np.rint(x_r)), 0, sensor.sites_h - 1).astype(int)
    with np.errstate(invalid="ignore"):
        seen = (x_r >= 0) & (np.abs(np.take_along_axis(truth_r, xi, axis=1) - truth) < 1.0)
    return truth, seen


def scenes() -> list[dict]:
    """Rendered pairs with their truth, at both resolutions."""
    world = default_world()
    look = default_appearance(world)
    full = RESOLUTIONS[0][1]
    rng = np.random.default_rng(2026)
    out = []
    for t in INSTANTS_S:
        left = _grey8(_camera(full, 1.0, 1).expose(world, look, t, rng))
        right = _grey8(_camera(full, -1.0, 2).expose(world, look, t, rng))
        for label, sensor, max_d, block in RESOLUTIONS:
            size = (sensor.sites_h, sensor.sites_v)
            pair = (left, right) if sensor == full else tuple(
                cv2.resize(img, size, interpolation=cv2.INTER_AREA) for img in (left, right))
            truth, seen = _truth(sensor, world, look, t)
            with np.errstate(invalid="ignore"):
                scored = seen & np.isfinite(truth) & (truth <= max_d)
            out.append({"label": label, "t": t, "left": pair[0], "right": pair[1],
                        "truth": truth, "scored": scored, "max_d": max_d, "block": block})
    return out


def matchers(max_d: int, block: int) -> dict[str, Callable[[np.ndarray, np.ndarray],
                                                           np.ndarray]]:
    num = max_d + 1
    bm = cv2.StereoBM.create(num, block)
    bm.setTextureThreshold(10)
    bm.setUniquenessRatio(10)
    bm.setSpeckleWindowSize(100)
    bm.setSpeckleRange(2)

    def sgbm(mode: int):
        return cv2.StereoSGBM.create(0, num, 5, P1=8 * 25, P2=32 * 25, disp12MaxDiff=1,
                                     uniquenessRatio=10, speckleWindowSize=100,
                                     speckleRange=2, mode=mode)

    def opencv(matcher) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        def run(left: np.ndarray, right: np.ndarray) -> np.ndarray:
            raw = matcher.compute(left, right)
            out = raw.astype(np.float32) / 16.0
            out[raw < 0] = np.nan            # invalid (minDisparity - 1, scaled by 16)
            return out
        return run

    return {
        "ours": lambda a, b: disparity(a, b, max_d),
        "ours, workers=2": lambda a, b: disparity(a, b, max_d, workers=2),
        "StereoBM": opencv(bm),
        "StereoSGBM": opencv(sgbm(cv2.STEREO_SGBM_MODE_SGBM)),
        "StereoSGBM 3-way": opencv(sgbm(cv2.STEREO_SGBM_MODE_SGBM_3WAY)),
        "StereoSGBM HH": opencv(sgbm(cv2.STEREO_SGBM_MODE_HH)),
    }


def score(est: np.ndarray, truth: np.ndarray, scored: np.ndarray) -> tuple[int, int, int, int]:
    """(scored pixels, with an estimate, > 1 px off, > 2 px off)."""
    have = scored & np.isfinite(est)
    err = np.abs(est[have] - truth[have])
    return int(scored.sum()), int(have.sum()), int((err > 1).sum()), int((err > 2).sum())


def run(label: str, group: list[dict]) -> dict[str, dict[str, float]]:
    """Pooled scores and median times of every matcher over the scenes of one resolution."""
    names = list(matchers(group[0]["max_d"], group[0]["block"]))
    counts = {name: np.zeros(4, np.int64) for name in names}
    times: dict[str, list[float]] = {name: [] for name in names}
    for scene in group:
        fns = matchers(scene["max_d"], scene["block"])
        for name, fn in fns.items():
            est = fn(scene["left"], scene["right"])          # warm-up; scored
            counts[name] += score(est, scene["truth"], scene["scored"])
        for _ in range(REPEATS):
            for name, fn in fns.items():
                start = time.perf_counter()
                fn(scene["left"], scene["right"])
                times[name].append(time.perf_counter() - start)
    out = {}
    for name in names:
        n, have, bad1, bad2 = counts[name]
        out[name] = {"bad1": bad1 / have, "bad2": bad2 / have, "density": have / n,
                     "badmiss": 1.0 - (have - bad1) / n,
                     "time": statistics.median(times[name])}
    return out


def main() -> None:
    all_scenes = scenes()
    print(f"{len(INSTANTS_S)} views of the default world, baseline {BASELINE_M} m, "
          f"50 dB noise; pooled scores")
    for label, _sensor, max_d, _block in RESOLUTIONS:
        group = [s for s in all_scenes if s["label"] == label]
        results = run(label, group)
        sgbm = results["StereoSGBM"]
        print(f"\n{label}, disparities 0 .. {max_d}, "
              f"{sum(int(s['scored'].sum()) for s in group)} scored pixels")
        print(f"  {'matcher':<20} {'bad>1px':>8} {'bad>2px':>8} {'density':>8} "
              f"{'bad|miss':>9} {'per pair':>9} {'vs SGBM':>8} {'pairs/s':>8}")
        for name, r in results.items():
            print(f"  {name:<20} {100 * r['bad1']:>7.3f}% {100 * r['bad2']:>7.3f}% "
                  f"{100 * r['density']:>7.2f}% {100 * r['badmiss']:>8.2f}% "
                  f"{1e3 * r['time']:>7.1f}ms {r['time'] / sgbm['time']:>7.2f}x "
                  f"{1.0 / r['time']:>8.1f}")
        ours = results["ours"]
        better = ours["bad1"] < sgbm["bad1"] and ours["bad2"] < sgbm["bad2"]
        ratio = ours["time"] / sgbm["time"]
        best = min(ours["time"], results["ours, workers=2"]["time"])
        print(f"  target: more accurate than StereoSGBM: {'met' if better else 'NOT met'}; "
              f"at most 2x its time: {'met' if ratio <= 2 else 'NOT met'} ({ratio:.2f}x); "
              f"25 pairs/s: {'met' if best <= 0.04 else 'NOT met'} "
              f"({1.0 / best:.1f}/s at best)")


if __name__ == "__main__":
    main()
