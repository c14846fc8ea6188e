"""The odometry worker, unchanged, on a replay: the same Odometry messages as it published
live from the recorded wheel encoders."""

from __future__ import annotations

from bus.session import open_session
from percept.bag.player import Player
from percept.bag.recorder import Recorder
from percept.config import parse
from processing.runner import find_worker
from processing.workers.odometry import OdometryWorker
from tests.conftest import free_port, wait_for
from tests.encoder_devices import LEFT, RIGHT
from tests.percept.replay_helpers import live_rig, run_on, settled

ODOMETRY = {"name": "odo", "kind": "odometry", "counts_per_rev": 4096,
            "counts_per_metre_left": 13038.9, "counts_per_metre_right": 13038.9,
            "wheel_base_m": 0.3}


def _odometry_run(session, config):
    """A worker on ``session``, once it subscribed: (worker, stop, thread)."""
    spec = find_worker(config.workers, "odo")
    worker = OdometryWorker(config, spec)
    return run_on(session, worker, config.bus.prefix)


def test_odometry_on_a_replay_equals_the_live_odometry(tmp_path):
    prefix = f"w{free_port()}"
    hub_endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = parse({"bus": {"prefix": prefix, "listen": [hub_endpoint]},
                    "worker": [ODOMETRY]}, "inline")
    odom_key = f"{prefix}/processing/odo/odom"
    worker = OdometryWorker(config, find_worker(config.workers, "odo"))
    with live_rig(tmp_path, config, hub_endpoint, [LEFT, RIGHT], 0.5, worker) as recorder:
        wait_for(lambda: odom_key in recorder.streams
                 and recorder.streams[odom_key].messages >= 200, 60, "200 live odometry steps")
    live = recorder.streams[odom_key]
    assert recorder.dropped == 0 and worker.counters["dropped"] == 0

    # the replay: play stands in for the daemon, the same worker config connects to it
    player_bus = parse({"bus": {"prefix": prefix, "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                        "worker": [ODOMETRY]}, "inline")
    session = open_session(player_bus.bus)
    client = open_session(player_bus.bus, as_tool=True, wait_s=20)
    replay = Recorder(client, tmp_path / "replay", [odom_key], prefix)
    replay.start()
    worker2, stop2, thread2 = _odometry_run(client, player_bus)
    try:
        player = Player(session, tmp_path / "live", rate=4.0, prefix=prefix,
                        keyexprs=[f"{prefix}/*/*/joint_state"])
        wait_for(player.matched, 10, "the worker to match")
        played = player.run()
        player.close()
        wait_for(lambda: replay.streams.get(odom_key) is not None
                 and replay.streams[odom_key].messages >= live.messages
                 and settled(worker2), 30, "the replayed odometry")
    finally:
        stop2.set()
        thread2.join(timeout=10)
        replay.stop()
        client.close()
        session.close()
    assert played.messages == sum(s.messages for k, s in recorder.streams.items()
                                  if k.endswith("/joint_state"))
    assert worker2.counters["dropped"] == 0

    def odometry(path):
        from mcap.reader import make_reader

        with open(next(path.glob("*.mcap")), "rb") as handle:
            return [(m.log_time, m.data) for _, c, m in make_reader(handle).iter_messages(
                log_time_order=False) if c.topic == "/processing/odo/odom"]

    live_odom, replayed_odom = odometry(tmp_path / "live"), odometry(tmp_path / "replay")
    assert len(live_odom) >= 200
    # the same steps, stamped alike, with the same bytes: pose, covariance, twist
    assert replayed_odom == live_odom
