"""Sonar filtering and occupancy-grid fusion against the shared simulated world."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from processing.range_filter import RangeFilter
from processing.sonar_map import (
    DEFAULT_RANGE_SIGMA_M,
    LOGODDS_LIMIT,
    CrossTalkFilter,
    OccupancyGrid,
    SonarMapper,
    SonarModel,
)
from sims.world import Pose2D, World, default_world

MODEL = SonarModel(field_of_view=math.radians(30.0), min_range=0.02, max_range=5.0,
                   range_sigma=0.02)
MOUNTS = {  # 8 sonars around a 0.4 m x 0.3 m robot, listed counter-clockwise
    "front": Pose2D.from_degrees(0.2, 0.0, 0.0),
    "front_left": Pose2D.from_degrees(0.2, 0.15, 45.0),
    "left": Pose2D.from_degrees(0.0, 0.15, 90.0),
    "rear_left": Pose2D.from_degrees(-0.2, 0.15, 135.0),
    "rear": Pose2D.from_degrees(-0.2, 0.0, 180.0),
    "rear_right": Pose2D.from_degrees(-0.2, -0.15, -135.0),
    "right": Pose2D.from_degrees(0.0, -0.15, -90.0),
    "front_right": Pose2D.from_degrees(0.2, -0.15, -45.0),
}
NAMES = list(MOUNTS)
NEIGHBOURS = [(NAMES[k], NAMES[(k + 1) % len(NAMES)]) for k in range(len(NAMES))]
TICK_S = 0.1

Reading = tuple[str, float, Pose2D, float]


def _simulate(world: World, duration_s: float, seed: int = 7) -> list[Reading]:
    """Readings of all sonars every 0.1 s; even-numbered sensors fire at the tick, odd ones
    50 ms later, so neighbours (overlapping beams) never ping within 29 ms of each other."""
    rng = np.random.default_rng(seed)
    out: list[Reading] = []
    for i in range(int(duration_s / TICK_S)):
        for k, name in enumerate(NAMES):
            stamp = i * TICK_S + (0.05 if k % 2 else 0.0)
            pose = world.sensor_pose(MOUNTS[name], stamp)
            r = world.nearest_in_cone(pose, MODEL.field_of_view / 2, MODEL.max_range)
            if math.isfinite(r):
                r += float(rng.normal(0.0, 0.01))
            out.append((name, stamp, pose, r))
    return out


def _mapper() -> SonarMapper:
    return SonarMapper(OccupancyGrid(0.05, 6.0, 4.0), CrossTalkFilter(NEIGHBOURS))


def _run(readings: list[Reading]) -> tuple[SonarMapper, Counter[str]]:
    mapper = _mapper()
    verdicts = Counter(mapper.add(n, t, p, r, MODEL) for n, t, p, r in readings)
    return mapper, verdicts


@pytest.fixture(scope="module")
def world() -> World:
    return default_world()


@pytest.fixture(scope="module")
def clearance(world: World) -> np.ndarray:
    """Distance [m] from each cell centre of the 6 m x 4 m, 5 cm grid to the nearest wall."""
    xs, ys = OccupancyGrid(0.05, 6.0, 4.0).cell_centres()
    return np.vectorize(world.clearance)(xs, ys)


@pytest.fixture(scope="module")
def loop_readings(world: World) -> list[Reading]:
    assert world.path is not None
    return _simulate(world, world.path.period)


# --- fusion over the scripted loop --------------------------------------------------------


def test_one_loop_of_eight_sonars_reproduces_the_floor_plan(loop_readings, clearance):
    mapper, verdicts = _run(loop_readings)
    assert verdicts["mapped"] > 0.9 * len(loop_readings)
    assert verdicts["cross_talk"] == 0  # staggered neighbours never clash
    grid = mapper.grid
    p, seen = grid.probabilities(), grid.observed()

    wall = clearance <= grid.resolution
    seen_wall = seen & wall
    assert seen_wall.sum() > 0.75 * wall.sum()
    assert (p[seen_wall] > 0.5).mean() > 0.9

    open_space = clearance > 0.3
    seen_open = seen & open_space
    assert seen_open.sum() > 0.9 * open_space.sum()
    assert (p[seen_open] < 0.5).mean() > 0.97


def test_injected_erroneous_readings_are_rejected_and_leave_free_space_free(
        world, clearance):
    readings = _simulate(world, 30.0, seed=3)
    spiked: list[Reading] = []
    spikes: list[Reading] = []
    injected: list[Reading] = []
    junk = [math.nan, -math.inf, 9.0, 0.01]   # not finite / beyond max / below min range
    for j, (name, stamp, pose, r) in enumerate(readings):
        spiked.append((name, stamp, pose, r))
        i, k = divmod(j, len(NAMES))
        if i < 10 or i % 15 != k or not 1.0 < r < MODEL.max_range:
            continue
        # A short echo 10 ms after the sensor's own ping (never within 29 ms of a neighbour's),
        # then a junk value.
        spike = (name, stamp + 0.01, pose, 0.5 * r)
        bad = (name, stamp + 0.012, pose, junk[len(spikes) % len(junk)])
        spikes.append(spike)
        injected += [spike, bad]
        spiked += [spike, bad]
    assert len(spikes) >= 40

    clean, _ = _run(readings)
    mapper = _mapper()
    grid = mapper.grid
    injected_ids = {id(rd) for rd in injected}
    spike_ids = {id(rd) for rd in spikes}
    injected_verdicts: list[str] = []
    spike_marks = 0
    for rd in spiked:
        if id(rd) not in injected_ids:
            mapper.add(*rd, MODEL)
            continue
        before = grid.logodds.copy()
        injected_verdicts.append(mapper.add(*rd, MODEL))
        assert np.array_equal(grid.logodds, before)  # a rejected reading leaves no trace
        if id(rd) in spike_ids:
            # Control: mapped unfiltered, the spike would have marked the cell it points at.
            _, _, pose, r = rd
            scratch = OccupancyGrid(grid.resolution, grid.width_m, grid.height_m)
            scratch.logodds[:] = before
            scratch.update(pose, r, MODEL)
            cell = grid.cell_of(*pose.transform_point(r, 0.0))
            spike_marks += bool(scratch.logodds[cell] > before[cell] + 0.3)
    assert len(injected_verdicts) == len(injected)
    assert "mapped" not in injected_verdicts
    assert set(injected_verdicts) == {"outlier", "not_finite", "out_of_range"}
    assert spike_marks == len(spikes)

    # The spikes also do not upset the range filters enough to change the map noticeably.
    assert (grid.logodds != clean.grid.logodds).mean() < 0.01
    open_space = clearance > 0.3
    occupied_clean = (clean.grid.probabilities() > 0.5) & open_space
    occupied_spiked = (grid.probabilities() > 0.5) & open_space
    assert occupied_spiked.sum() <= occupied_clean.sum() + 2


def test_mapper_verdicts():
    grid = OccupancyGrid(0.05, 4.0, 4.0, origin=(-2.0, -2.0))
    mapper = SonarMapper(grid, CrossTalkFilter(), filter_factory=lambda: RangeFilter(window=3))
    pose = Pose2D()
    assert mapper.add("a", 0.0, pose, math.nan, MODEL) == "not_finite"
    assert mapper.add("a", 0.1, pose, -math.inf, MODEL) == "not_finite"
    assert not grid.observed().any()
    assert mapper.add("a", 0.2, pose, 1.0, MODEL) == "warming_up"
    assert mapper.add("a", 0.3, pose, 1.0, MODEL) == "mapped"
    assert mapper.add("b", 0.31, pose, 0.4, MODEL) == "cross_talk"
    assert mapper.add("a", 0.4, pose, 6.0, MODEL) == "out_of_range"
    before = grid.logodds.copy()
    assert mapper.add("c", 1.0, Pose2D(0.0, 0.0, math.pi), math.inf, MODEL) == "mapped"
    assert (grid.logodds <= before).all() and (grid.logodds < before).any()
    quiet = SonarMapper(OccupancyGrid(0.05, 4.0, 4.0, origin=(-2.0, -2.0)),
                        clear_on_no_echo=False)
    assert quiet.add("c", 0.0, pose, math.inf, MODEL) == "no_echo"
    assert not quiet.grid.observed().any()


# --- cross-talk filter --------------------------------------------------------------------


def test_crosstalk_rejects_a_disagreeing_neighbour_within_the_window():
    f = CrossTalkFilter()  # all beams overlap
    assert f.accept("a", 0.000, 2.0)
    assert not f.accept("b", 0.010, 0.8)       # heard a's ping 10 ms later
    assert f.accept("b", 0.040, 0.8)           # 30 ms after b's last ping, 40 after a's
    assert f.accept("a", 0.100, 2.0)


def test_crosstalk_accepts_agreeing_ranges_and_separated_pings():
    f = CrossTalkFilter(range_sigma=0.02)
    assert f.accept("a", 0.0, 2.0)
    assert f.accept("b", 0.01, 2.05)           # within 3 sigma = 6 cm: same surface
    assert not f.accept("c", 0.02, 2.2)        # 20 cm off b's (10 ms) and a's (20 ms)
    assert f.accept("d", 0.02 + 0.029 + 0.001, 0.5)  # last ping (c) > 29 ms ago
    assert f.accept("a", 0.2, 1.0)
    assert f.accept("a", 0.201, 3.0)           # the same sensor never cross-talks with itself


def test_crosstalk_only_between_listed_overlapping_pairs():
    f = CrossTalkFilter(overlaps=[("front", "front_left")], min_separation_s=0.029)
    assert f.overlap("front_left", "front") and not f.overlap("front", "rear")
    assert f.accept("front", 0.0, 1.0)
    assert f.accept("rear", 0.005, 3.0)        # rear does not overlap front
    assert not f.accept("front_left", 0.01, 2.0)
    assert f.accept("front_left", 0.05, 2.0)


def test_crosstalk_infinite_and_nan_ranges():
    f = CrossTalkFilter()
    assert f.accept("a", 0.0, math.inf)
    assert f.accept("b", 0.01, math.inf)       # two "no echo" readings agree
    assert not f.accept("c", 0.02, 1.0)
    g = CrossTalkFilter()
    assert g.accept("a", 0.0, 1.0)
    assert not g.accept("b", 0.01, math.nan)


# --- single update geometry ---------------------------------------------------------------


def test_single_update_geometry():
    grid = OccupancyGrid(0.05, 4.0, 4.0, origin=(-2.0, -2.0))
    model = SonarModel(math.radians(30.0), 0.02, 5.0)
    assert grid.update(Pose2D(0.0, 0.0, 0.0), 1.0, model)
    p = grid.probabilities()

    def at(x: float, y: float) -> float:
        return float(p[grid.cell_of(x, y)])

    assert at(1.0, 0.0) > 0.6                  # on the echo arc
    assert at(0.5, 0.0) < 0.4                  # free space before the echo
    # The arc spans the cone: 1 m at 10 deg off the axis (the cell centre is within 3.5 cm).
    assert at(math.cos(math.radians(10.0)), math.sin(math.radians(10.0))) > 0.5
    assert at(math.cos(math.radians(25.0)), math.sin(math.radians(25.0))) == 0.5
    assert at(0.5, 0.5) == 0.5                 # outside the cone
    assert at(-0.5, 0.0) == 0.5                # behind the sensor
    assert at(1.5, 0.0) == 0.5                 # beyond the echo
    assert at(1.0 + 3 * model.range_sigma + grid.resolution, 0.0) == 0.5


def test_update_rotated_pose_and_no_echo():
    grid = OccupancyGrid(0.1, 10.0, 10.0, origin=(-5.0, -5.0))
    model = SonarModel(math.radians(20.0), 0.1, 3.0, 0.03)
    grid.update(Pose2D(1.0, 1.0, math.pi / 2), math.inf, model)
    p = grid.probabilities()
    assert p[grid.cell_of(1.0, 3.8)] < 0.5     # cleared up to max_range
    assert p[grid.cell_of(1.0, 4.3)] == 0.5    # beyond max_range
    assert p[grid.cell_of(2.0, 2.0)] == 0.5    # outside the cone
    assert not (p > 0.5).any()                 # no echo, nothing occupied


@pytest.mark.parametrize("bad", [math.nan, -math.inf, 0.05, 3.5])
def test_invalid_ranges_are_ignored(bad):
    grid = OccupancyGrid(0.1, 4.0, 4.0, origin=(-2.0, -2.0))
    model = SonarModel(math.radians(30.0), 0.1, 3.0)
    assert not grid.update(Pose2D(), bad, model)
    assert not grid.observed().any()


def test_logodds_are_clamped():
    grid = OccupancyGrid(0.05, 4.0, 4.0, origin=(-2.0, -2.0))
    model = SonarModel(math.radians(30.0), 0.02, 5.0, p_occupied=0.95, p_free=0.05)
    for _ in range(20):
        grid.update(Pose2D(), 1.0, model)
    assert grid.logodds.max() == pytest.approx(LOGODDS_LIMIT)
    assert grid.logodds.min() == pytest.approx(-LOGODDS_LIMIT)


def test_cone_partly_outside_the_grid():
    grid = OccupancyGrid(0.05, 2.0, 2.0)
    model = SonarModel(math.radians(30.0), 0.02, 5.0)
    assert grid.update(Pose2D(1.0, 1.0, math.pi / 4), 3.0, model)   # arc lies outside
    assert not grid.update(Pose2D(-3.0, 1.0, math.pi), 1.0, model)  # cone misses the grid
    assert not (grid.probabilities() > 0.5).any()
    assert grid.observed()[grid.cell_of(1.5, 1.5)]


# --- conversions and the model ------------------------------------------------------------


def test_occupancy_grid_data_conversion():
    grid = OccupancyGrid(0.5, 2.0, 1.0)
    assert (grid.rows, grid.cols) == (2, 4)
    grid.logodds[0, 1] = 10.0
    grid.logodds[0, 2] = -10.0
    grid.logodds[1, 0] = 0.0005          # below the unknown threshold
    grid.logodds[1, 3] = math.log(0.7 / 0.3)
    data = grid.to_occupancy_grid_data()
    assert data.dtype == np.int8 and data.shape == (8,)
    assert data.tolist() == [-1, 100, 0, -1, -1, -1, -1, 70]
    grid.logodds[:] = np.linspace(-10, 10, 8, dtype=np.float32).reshape(2, 4)
    values = grid.to_occupancy_grid_data()
    assert values.min() >= 0 and values.max() <= 100
    assert np.all(np.diff(values.astype(int)) >= 0)


def test_sonar_model_from_range_message():
    m = SonarModel.from_range_message(0.5, 0.2, 6.0, 0.0009)
    assert m.field_of_view == 0.5 and m.min_range == 0.2 and m.max_range == 6.0
    assert m.range_sigma == pytest.approx(0.03)
    assert SonarModel.from_range_message(0.5, 0.2, 6.0, 0.0).range_sigma == DEFAULT_RANGE_SIGMA_M
    assert SonarModel.from_range_message(0.5, 0.2, 6.0, -1.0).range_sigma == DEFAULT_RANGE_SIGMA_M
    with pytest.raises(ValueError):
        SonarModel(0.5, 1.0, 0.5)
    with pytest.raises(ValueError):
        SonarModel(0.5, 0.2, 6.0, p_free=0.6)
