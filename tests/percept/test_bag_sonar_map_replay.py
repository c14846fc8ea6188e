"""The sonar map worker, unchanged, on a replay of a recording of four sonar twins and the
ground-truth pose: the map it builds against the map it built live.

The worker is deterministic given the same inputs in the same order: each step depends
only on the messages (the pose is the latest ``Odometry`` handled, not interpolated; the
median windows, the cross-talk filter and the publish period run on the attachments'
acquisition times, never on a clock), and the same float32 arithmetic in the same order
gives the same bits. The test checks this exactly: each worker's own sequence of handled
inputs, fed again to a fresh worker off the bus, rebuilds its grid bit for bit.

The order is the same live and on a replay: the worker has two Zenoh subscribers (the
sonars' ``*/*/range`` and the pose key), and both put their samples in its inbox from
Zenoh's network thread (``Callback(indirect=False)``, :mod:`processing.worker`), so the
inbox holds them in the order the link delivered them, and the player republishes in the
recorded receive order. (With zenoh-python's default, a Python thread per subscriber, a
reading arriving close to a pose update was queued before or after it as those threads were
scheduled: 1-5 readings of ~250 took the neighbouring pose, ~2 cm away, and 22-48 of the
19,200 cells differed.) So the replay must reproduce the live run exactly: the same readings
and poses in the same interleaving, the same verdicts, the same grid bit for bit, and every
published map byte for byte at the same stamps.
"""

from __future__ import annotations

import numpy as np

from bus import messages
from bus.session import open_session
from percept.bag.player import Player
from percept.bag.recorder import Recorder
from percept.config import parse
from processing.runner import find_worker
from processing.workers.sonar_map import SonarMapWorker
from tests.conftest import free_port, wait_for
from tests.percept.replay_helpers import live_rig, run_on, settled

# front and front_left face 30 degrees apart: within the worker's cross-talk angle, so the
# (stamp-driven) cross-talk filter is exercised too
SONARS = [("front", [0.2, 0.0, 0.0]), ("front_left", [0.18, 0.08, 30.0]),
          ("left", [0.0, 0.15, 90.0]), ("right", [0.0, -0.15, -90.0])]
DEVICES = [{"name": n, "kind": "maxbotix", "model": "HRLV", "twin": True, "mount": m}
           for n, m in SONARS]
# a queue no burst of the replay (rate 4) can overflow: the worker must see every input
MAP = {"name": "map", "kind": "sonar_map", "width_m": 8.0, "height_m": 6.0,
       "origin_x": -1.0, "origin_y": -1.0, "publish_period_s": 0.5, "queue": 100_000}
RECORD_S = 6.0          # of acquisition time (the ground truth's stamps)


def _observed(worker):
    """Keeps, on ``worker.seen``, every input the worker handles, in its order (the worker's
    loop calls ``self.handle``; the instance attribute wraps the method unchanged)."""
    worker.seen = []
    handle = worker.handle

    def observed(key, msgtype, message, stamp_ns):
        worker.seen.append((key, msgtype, message, stamp_ns))
        handle(key, msgtype, message, stamp_ns)

    worker.handle = observed
    return worker


def _map_run(session, config):
    """A worker on ``session``, once it subscribed: (worker, stop, thread)."""
    spec = find_worker(config.workers, "map")
    worker = _observed(SonarMapWorker(config, spec))
    return run_on(session, worker, config.bus.prefix)


class _PoseSpan:
    """Seconds of acquisition time between the first pose ``worker`` took and its latest."""

    def __init__(self, worker):
        self.worker, self.first_ns = worker, 0

    def __call__(self):
        stamp = self.worker.pose.stamp_ns
        self.first_ns = self.first_ns or stamp
        return (stamp - self.first_ns) / 1e9


def _maps(path):
    """(log time, CDR bytes) of every map the bag at ``path`` holds, in file order."""
    from mcap.reader import make_reader

    with open(next(path.glob("*.mcap")), "rb") as handle:
        return [(m.log_time, m.data) for _, c, m in make_reader(handle).iter_messages(
            log_time_order=False) if c.topic == "/processing/map/map"]


def _offline(config, seen):
    """A fresh worker, off the bus, fed ``seen`` in order: (its grid, per reading the pose
    it was mapped from and its verdict, both None before the first pose)."""
    worker = SonarMapWorker(config, find_worker(config.workers, "map"))
    worker.publish = lambda *args: None
    verdicts = []
    worker.tally = verdicts.append
    poses, outcomes = {}, {}
    for key, msgtype, message, stamp_ns in seen:
        before = len(verdicts)
        if msgtype == messages.RANGE:
            poses[key, stamp_ns] = worker.pose.pose
        worker.handle(key, msgtype, message, stamp_ns)
        if msgtype == messages.RANGE:
            outcomes[key, stamp_ns] = verdicts[-1] if len(verdicts) > before else None
    return worker.grid.logodds, poses, outcomes


def test_sonar_map_on_a_replay_matches_the_live_map(tmp_path):
    prefix = f"s{free_port()}"
    pose_key = f"{prefix}/sim/ground_truth/odom"
    range_keys = f"{prefix}/*/*/range"
    map_key = f"{prefix}/processing/map/map"
    hub_endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = parse({"bus": {"prefix": prefix, "listen": [hub_endpoint]},
                    "device": DEVICES, "worker": [MAP]}, "inline")
    spec = find_worker(config.workers, "map")
    worker = _observed(SonarMapWorker(config, spec))
    span = _PoseSpan(worker)
    with live_rig(tmp_path, config, hub_endpoint, DEVICES, 0.4, worker) as recorder:
        wait_for(lambda: span() >= RECORD_S and worker.verdicts.get("mapped", 0) >= 50, 60,
                 f"{RECORD_S} s of ground truth and 50 mapped readings")
    assert recorder.dropped == 0 and worker.counters["dropped"] == 0
    inputs = {k: s.messages for k, s in recorder.streams.items()
              if k == pose_key or k.endswith("/range")}
    assert len(inputs) == len(SONARS) + 1, sorted(recorder.streams)
    # the recording holds what the worker handled
    assert worker.counters["received"] == len(worker.seen) == sum(inputs.values())
    live_maps = _maps(tmp_path / "live")
    assert len(live_maps) >= 5

    # the replay: play stands in for the daemon, the same worker config connects to it
    player_bus = parse({"bus": {"prefix": prefix, "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                        "device": DEVICES, "worker": [MAP]}, "inline")
    session = open_session(player_bus.bus)
    client = open_session(player_bus.bus, as_tool=True, wait_s=20)
    replay = Recorder(client, tmp_path / "replay", [map_key], prefix)
    replay.start()
    worker2, stop2, thread2 = _map_run(client, player_bus)
    player = None
    try:
        player = Player(session, tmp_path / "live", rate=4.0, prefix=prefix,
                        keyexprs=[range_keys, pose_key])
        assert player.keys == sorted(inputs)
        # every key played reaches the worker (Player.matched() is true for any one)
        wait_for(lambda: all(s.publisher.matching_status.matching
                             for s in player._publishers.values()), 10,
                 "the worker to match every sonar and the pose")
        played = player.run()
        wait_for(lambda: worker2.counters["received"] >= played.messages
                 and settled(worker2)
                 and replay.streams.get(map_key) is not None
                 and replay.streams[map_key].messages >= len(live_maps), 30,
                 "the replayed map")
    finally:
        if player is not None:
            player.close()
        stop2.set()
        thread2.join(timeout=10)
        replay.stop()
        client.close()
        session.close()
    assert played.messages == sum(inputs.values())
    assert worker2.counters["received"] == len(worker2.seen) == len(worker.seen)
    assert worker2.counters["dropped"] == 0 and worker2.counters["errors"] == 0

    # a map worth comparing: readings mapped, free floor and echoes in it
    assert worker.verdicts.get("mapped", 0) >= 50, worker.verdicts
    assert int(worker.grid.observed().sum()) > 200
    assert (worker.grid.logodds > 0).any() and (worker.grid.logodds < 0).any()

    # the same inputs: the readings in one order, the poses in one order
    def stream(seen, pose):
        return [(k, s, m.range if t == messages.RANGE else m.pose.pose.position.x)
                for k, t, m, s in seen if (k == pose_key) == pose]

    for pose in (False, True):
        assert stream(worker2.seen, pose) == stream(worker.seen, pose)
    # the worker is deterministic: its inputs in its order rebuild its grid, bit for bit
    live_grid, live_poses, live_verdicts = _offline(config, worker.seen)
    replay_grid, replay_poses, replay_verdicts = _offline(player_bus, worker2.seen)
    assert np.array_equal(live_grid, worker.grid.logodds)
    assert np.array_equal(replay_grid, worker2.grid.logodds)

    # the same verdict for every reading (none is "before the first pose" in one run only)
    assert replay_verdicts == live_verdicts
    assert worker2.verdicts == worker.verdicts
    # the same interleaving of the two inputs, hence the same pose for every reading
    assert [(k, s) for k, _, _, s in worker2.seen] == [(k, s) for k, _, _, s in worker.seen]
    assert replay_poses == live_poses
    assert np.array_equal(worker2.grid.logodds, worker.grid.logodds)
    assert _maps(tmp_path / "replay") == live_maps
