"""Processing figures: time per update of each algorithm at realistic sizes, against a
straightforward baseline, and each worker's CPU while the built-in robot runs.

* Sonar map: one reading into a 20 m x 20 m grid at 5 cm (6 m echo, 30 deg cone), against
  the same inverse sensor model as a pure-Python loop over the cone's bounding box; the
  input rate is 8 sonars at 20 Hz = 160 updates/s.
* Laser: a 361-ray scan to points + corridor obstacle + split-and-merge at 75 Hz, against a
  pure-Python point conversion and corridor search.
* Odometry (50 Hz), least-squares pose with 6 landmarks, one EKF predict + correct.
* Worker CPU: `percept run --workers` on the built-in robot; each worker process's CPU from
  /proc over a window.
"""

from __future__ import annotations

import math
import os
import subprocess
import time

import numpy as np

from bench.common import cpu_seconds, free_port, percept, stop
from processing.laser import ScannerMount, corridor_obstacle, extract_lines, scan_to_points
from processing.odometry import DiffDriveOdometry, WheelCalibration
from processing.sonar_map import OccupancyGrid, SonarModel
from sims.world import Pose2D, default_world


def per_call(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - start) / repeat)
    return best


def python_grid_update(grid: OccupancyGrid, pose: Pose2D, r: float, model: SonarModel) -> None:
    """The baseline: the same cone, free space and echo arc, one cell at a time."""
    half = model.field_of_view / 2
    reach = r + 2 * model.range_sigma
    res = grid.resolution
    lo_free, lo_occ = math.log(0.35 / 0.65), math.log(0.7 / 0.3)
    c0 = int((pose.x - reach - grid.origin[0]) / res)
    c1 = int((pose.x + reach - grid.origin[0]) / res) + 1
    r0 = int((pose.y - reach - grid.origin[1]) / res)
    r1 = int((pose.y + reach - grid.origin[1]) / res) + 1
    for row in range(max(0, r0), min(grid.rows, r1)):
        y = grid.origin[1] + (row + 0.5) * res - pose.y
        for col in range(max(0, c0), min(grid.cols, c1)):
            x = grid.origin[0] + (col + 0.5) * res - pose.x
            d = math.hypot(x, y)
            if d > reach or abs(math.remainder(math.atan2(y, x) - pose.yaw, math.tau)) > half:
                continue
            if d < r - 2 * model.range_sigma:
                grid.logodds[row, col] += lo_free
            else:
                grid.logodds[row, col] += lo_occ


def python_points_and_corridor(ranges, angle_min, inc, mount, half_width):
    points = []
    for i, r in enumerate(ranges):
        if not math.isfinite(r):
            continue
        a = mount.yaw + angle_min + i * inc - math.pi / 2
        points.append((mount.x + r * math.cos(a), mount.y + r * math.sin(a)))
    best = math.inf
    for x, y in points:
        if abs(y) <= half_width and x > 0 and x < best:
            best = x
    return points, best


def algorithms() -> list[tuple[str, float, float | None, float]]:
    """(name, seconds per call, baseline seconds per call or None, calls per second needed)."""
    out = []
    model = SonarModel(math.radians(30), 0.15, 6.5, 0.02)
    grid = OccupancyGrid(0.05, 20.0, 20.0, (-10.0, -10.0))
    pose = Pose2D(0.3, -0.2, 0.4)
    ours = per_call(lambda: grid.update(pose, 6.0, model), 200)
    base = per_call(lambda: python_grid_update(grid, pose, 6.0, model), 3)
    out.append(("sonar map update (20 m grid, 5 cm, 6 m echo)", ours, base, 160.0))

    world = default_world()
    theta = np.radians(np.arange(361) * 0.5)
    ranges = world.raycast(Pose2D(1.0, 1.0, 0.3), theta - math.pi / 2, 80.0)
    mount = ScannerMount(0.1, 0.0, 0.0)

    def laser() -> None:
        pts = scan_to_points(ranges, 0.0, math.radians(0.5), mount)
        corridor_obstacle(pts, 0.25, 0.15, front_offset_m=0.2)
        extract_lines(pts)

    import cv2

    pts = scan_to_points(ranges, 0.0, math.radians(0.5), mount)
    contour = pts.astype(np.float32).reshape(-1, 1, 2)
    out.append(("laser: points + corridor + split-and-merge (361 rays)", per_call(laser, 200),
                None, 75.0))
    out.append(("split-and-merge vs OpenCV approxPolyDP (split only)",
                per_call(lambda: extract_lines(pts), 200),
                per_call(lambda: cv2.approxPolyDP(contour, 0.03, False), 2000), 75.0))
    out.append(("laser: points + corridor only (361 rays)", per_call(lambda: corridor_obstacle(
        scan_to_points(ranges, 0.0, math.radians(0.5), mount), 0.25, 0.15), 500),
        per_call(lambda: python_points_and_corridor(ranges, 0.0, math.radians(0.5), mount,
                                                    0.25), 100), 75.0))
    odo = DiffDriveOdometry(WheelCalibration(4000.0, 4000.0, 0.3))
    counter = iter(range(10**9))

    def odometry_step() -> None:
        i = next(counter)
        odo.update(i * 10, i * 11, i * 0.02)

    def python_odometry_step(state=[0.0, 0.0, 0.0, 0, 0]) -> None:   # noqa: B006
        """Baseline: the same arc model in plain Python, no covariance."""
        state[3] += 10
        state[4] += 11
        d_l, d_r = 10 / 4000.0, 11 / 4000.0
        d, dtheta = (d_l + d_r) / 2, (d_r - d_l) / 0.3
        state[0] += d * math.cos(state[2] + dtheta / 2)
        state[1] += d * math.sin(state[2] + dtheta / 2)
        state[2] += dtheta

    out.append(("odometry update (with covariance)", per_call(odometry_step, 2000),
                per_call(python_odometry_step, 20000), 50.0))
    try:
        from processing import landmark_localisation as ll

        landmarks = np.array([[0.0, 5.0], [2.0, 6.0], [-3.0, 4.0], [4.0, 3.0], [-1.0, 7.0],
                              [3.0, 8.0]])
        truth = ll.Pose(0.5, 0.2, 0.1)
        bearings = ll.bearings_from_pose(truth, landmarks)
        seed = ll.Pose(0.8, 0.0, 0.2)
        def numeric_gauss_newton() -> None:
            """Baseline: plain Gauss-Newton with a finite-difference Jacobian, 10 steps."""
            q = seed.as_array()
            for _ in range(10):
                r = bearings - ll.bearings_from_pose(ll.Pose.from_array(q), landmarks)
                jac = np.empty((len(r), 3))
                for k in range(3):
                    dq = np.zeros(3)
                    dq[k] = 1e-6
                    jac[:, k] = (ll.bearings_from_pose(ll.Pose.from_array(q + dq), landmarks)
                                 - ll.bearings_from_pose(ll.Pose.from_array(q), landmarks)) / 1e-6
                q = q + np.linalg.lstsq(jac, r, rcond=None)[0]

        out.append(("least-squares pose, 6 landmarks (LM, analytic)", per_call(
            lambda: ll.least_squares_pose(landmarks, bearings, seed), 200),
            per_call(numeric_gauss_newton, 100), 25.0))
    except (ImportError, AttributeError, TypeError) as exc:  # module API still moving
        out.append((f"least-squares pose: unavailable ({exc})", math.nan, None, 25.0))
    return out


def worker_cpu(window_s: float = 15.0) -> dict[str, float]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = percept("run", "--workers", "--listen", endpoint, stderr=subprocess.DEVNULL)
    try:
        time.sleep(6.0)   # twins boot, the LIDAR starts up, workers subscribe
        children = {}
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                with open(f"/proc/{pid}/cmdline", "rb") as handle:
                    argv = handle.read().split(b"\0")
                with open(f"/proc/{pid}/stat") as handle:
                    parent = int(handle.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            if parent == daemon.pid and b"worker" in argv:
                children[argv[argv.index(b"worker") + 1].decode()] = int(pid)
        children["daemon (9 devices)"] = daemon.pid
        start = {name: cpu_seconds(pid) for name, pid in children.items()}
        t0 = time.monotonic()
        time.sleep(window_s)
        elapsed = time.monotonic() - t0
        return {name: (cpu_seconds(pid) - start[name]) / elapsed
                for name, pid in children.items()}
    finally:
        stop(daemon, timeout=20)


def main() -> None:
    print(f"{'algorithm':<56} {'per call':>10} {'baseline':>10} {'speed-up':>9} "
          f"{'rate':>7} {'% core':>7}")
    for name, t, base, rate in algorithms():
        if not base:
            speedup = f"{'-':>9}"
        elif base >= t:
            speedup = f"{base / t:>5.0f}x up"
        else:
            speedup = f"{t / base:>3.0f}x slow"
        base_text = f"{base * 1e6:>8.0f}us" if base else f"{'-':>10}"
        print(f"{name:<56} {t * 1e6:>8.1f}us {base_text} {speedup} {rate:>6.0f}/s "
              f"{100 * t * rate:>6.2f}%")
    print("\nworker CPU with the built-in robot (`percept run --workers`), % of one core "
          "(target < 10 % each):")
    for name, share in sorted(worker_cpu().items()):
        print(f"  {name:<24} {100 * share:>6.2f} %")


if __name__ == "__main__":
    main()
