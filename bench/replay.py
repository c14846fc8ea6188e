"""A replay of the built-in robot against its live run: the odometry and sonar map workers
live on the robot (one session shared with the recorder, subscribed before the daemon
starts, so the workers and the recording see every input from the first), then the
recording of their inputs played (`percept.bag.player.Player`, standing in for the daemon)
to fresh workers of the same config. Prints the messages recorded, whether the replayed
odometry is the live odometry message for message (count, first mismatch), whether the
replayed final sonar grid is the live one (cells differing, largest difference), and the
wall times. Both runs' workers get a queue no replay burst can fill (100,000 inputs), so a
difference is the workers', not a drop; their drops are printed.

The recording subscribes to the workers' key expressions only (the odometry's two encoder
kinds, the sonars' ranges, the ground-truth pose, the two workers' outputs): one subscriber
each, all queuing from Zenoh's network thread as the workers' do, so the bag keeps the
link's interleaving of those key expressions. (With zenoh-python's default, a Python thread
per subscriber, a 60 s run replayed 5,489 of 5,578 odometry messages with the first mismatch
at message 7 and 549 of 19,200 grid cells different: the left wheel on can_encoder and the
right on canopen_encoder, the ranges and the poses, interleaved differently on the replay.)

    python -m bench.replay [--seconds S] [--rate R] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from mcap.reader import make_reader

from bench.common import free_port

ODOMETRY, SONAR_MAP = "odometry", "sonar_map"
QUEUE = 100_000


def _wait(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what}")
        tick.wait(0.05)


def _config(listen: str, connect: tuple[str, ...] = ()) -> Any:
    """The built-in robot's config on ``listen`` (and ``connect``), its two workers with the
    big queue."""
    from percept.config import load_default

    config = load_default()
    bus = dataclasses.replace(config.bus, listen=(listen,), connect=connect)
    workers = tuple(dataclasses.replace(w, queue=QUEUE) if w.name in (ODOMETRY, SONAR_MAP)
                    else w for w in config.workers)
    return dataclasses.replace(config, bus=bus, workers=workers)


def _start_workers(session: Any, config: Any) -> tuple[dict[str, Any], threading.Event,
                                                       list[threading.Thread]]:
    """The odometry and sonar map workers on ``session``, once both answer their status
    (declared after their subscribers)."""
    from processing.runner import find_worker
    from processing.workers.odometry import OdometryWorker
    from processing.workers.sonar_map import SonarMapWorker

    stop = threading.Event()
    workers = {ODOMETRY: OdometryWorker(config, find_worker(config.workers, ODOMETRY)),
               SONAR_MAP: SonarMapWorker(config, find_worker(config.workers, SONAR_MAP))}
    threads = [threading.Thread(target=w.run, args=(stop, None, session), daemon=True)
               for w in workers.values()]
    for thread in threads:
        thread.start()
    for worker in workers.values():
        key = f"{worker.base_key}/status"
        _wait(lambda key=key: any(r.ok is not None for r in session.get(key, timeout=1.0)),
              30, f"{key} to answer")
    return workers, stop, threads


def _settled(worker: Any) -> bool:
    c = worker.counters
    return c["received"] == c["processed"] + c["undecodable"] + c["errors"]


def _stop_workers(workers: dict[str, Any], stop: threading.Event,
                  threads: list[threading.Thread]) -> None:
    _wait(lambda: all(_settled(w) for w in workers.values()), 60,
          "the workers to finish their inputs")
    stop.set()
    for thread in threads:
        thread.join(timeout=15)


def _matches(keyexprs: list[str], key: str) -> bool:
    return any(zenoh.KeyExpr(k).intersects(zenoh.KeyExpr(key)) for k in keyexprs)


def _outputs(bag: Path, prefix: str) -> dict[str, list[tuple[int, bytes]]]:
    """(log time, CDR bytes) per key of the workers' outputs in ``bag``, in file order."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(next(bag.glob("*.mcap")), "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            key = channel.metadata["percept_key"]
            if key.startswith(f"{prefix}/processing/"):
                out.setdefault(key, []).append((message.log_time, message.data))
    return out


def live(tmp: Path, seconds: float) -> dict[str, Any]:
    """The robot for ``seconds`` (from its first recorded input) with the two workers and the
    recorder on one hub session the daemon connects to."""
    from bus.session import open_session
    from percept.bag.recorder import Recorder
    from percept.robot import robot_daemon

    hub_endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = _config(hub_endpoint)
    prefix = config.bus.prefix
    hub = open_session(config.bus)
    workers, stop, threads = _start_workers(hub, config)
    inputs = sorted({k for w in workers.values() for k in w.inputs()})
    outputs = [f"{w.base_key}/**" for w in workers.values()]
    recorder = Recorder(hub, tmp / "live", inputs + outputs, prefix)
    recorder.start()
    daemon = robot_daemon(_config(f"tcp/127.0.0.1:{free_port()}", (hub_endpoint,)))
    started = time.monotonic()
    daemon.start()
    try:
        _wait(lambda: recorder.messages > 0, 120, "the first input")
        first = time.monotonic()
        time.sleep(seconds)
    finally:
        end = time.monotonic()
        daemon.shutdown()
        try:
            _stop_workers(workers, stop, threads)
        finally:
            recorder.stop()
            hub.close()
    wall = end - first
    streams = recorder.streams
    return {"config": config, "workers": workers, "inputs": inputs,
            "recorded": recorder.messages, "recorder_dropped": recorder.dropped,
            "recorded_inputs": sum(s.messages for k, s in streams.items()
                                   if _matches(inputs, k)),
            "per_worker_inputs": {n: sum(s.messages for k, s in streams.items()
                                         if _matches(list(w.inputs()), k))
                                  for n, w in workers.items()},
            "startup_s": first - started, "wall_s": wall,
            "outputs": _outputs(tmp / "live", prefix)}


def replay(tmp: Path, recorded: dict[str, Any], rate: float) -> dict[str, Any]:
    """The recording's inputs played to fresh workers; their outputs recorded."""
    from bus.session import open_session
    from percept.bag.player import Player
    from percept.bag.recorder import Recorder

    config = _config(f"tcp/127.0.0.1:{free_port()}")
    prefix = config.bus.prefix
    session = open_session(config.bus)
    client = open_session(config.bus, as_tool=True, wait_s=20)
    workers, stop, threads = _start_workers(client, config)
    outputs = [f"{w.base_key}/**" for w in workers.values()]
    recorder = Recorder(client, tmp / "replay", outputs, prefix)
    recorder.start()
    player = None
    try:
        player = Player(session, tmp / "live", rate=rate, prefix=prefix,
                        keyexprs=recorded["inputs"])
        _wait(lambda: all(s.publisher.matching_status.matching
                          for s in player._publishers.values()), 20,
              "the workers to match every key played")
        start = time.monotonic()
        stats = player.run()
        played_s = time.monotonic() - start
        wanted = recorded["per_worker_inputs"]
        _wait(lambda: all(workers[n].counters["received"] >= wanted[n] for n in workers), 120,
              "every input played to reach its worker")
        _stop_workers(workers, stop, threads)
        settled_s = time.monotonic() - start
        _wait(lambda: recorder.queued() == 0, 30, "the replay recorder's queue")
    finally:
        if player is not None:
            player.close()
        stop.set()
        recorder.stop()
        client.close()
        session.close()
    return {"workers": workers, "played": stats.messages, "max_late_s": stats.max_late_s,
            "wall_s": played_s, "settled_s": settled_s,
            "outputs": _outputs(tmp / "replay", prefix)}


def _first_mismatch(a: list, b: list) -> int | None:
    for index, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return index
    return None if len(a) == len(b) else min(len(a), len(b))


def run(seconds: float, rate: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="percept-replay-") as tmp_name:
        tmp = Path(tmp_name)
        rec = live(tmp, seconds)
        rep = replay(tmp, rec, rate)
    prefix = rec["config"].bus.prefix
    odom_key = f"{prefix}/processing/{ODOMETRY}/odom"
    map_key = f"{prefix}/processing/{SONAR_MAP}/map"
    live_odom = rec["outputs"].get(odom_key, [])
    replay_odom = rep["outputs"].get(odom_key, [])
    live_maps = rec["outputs"].get(map_key, [])
    replay_maps = rep["outputs"].get(map_key, [])
    live_grid = rec["workers"][SONAR_MAP].grid.logodds
    replay_grid = rep["workers"][SONAR_MAP].grid.logodds
    differ = live_grid != replay_grid
    return {
        "seconds": seconds, "rate": rate,
        "recorded": rec["recorded"], "recorded_inputs": rec["recorded_inputs"],
        "recorded_outputs": rec["recorded"] - rec["recorded_inputs"],
        "recorder_dropped": rec["recorder_dropped"], "played": rep["played"],
        "inputs": {n: [rec["workers"][n].counters["received"],
                       rep["workers"][n].counters["received"]] for n in rec["workers"]},
        "dropped": {n: [rec["workers"][n].counters["dropped"],
                        rep["workers"][n].counters["dropped"]] for n in rec["workers"]},
        "errors": {n: [rec["workers"][n].counters["errors"],
                       rep["workers"][n].counters["errors"]] for n in rec["workers"]},
        "odometry": [len(live_odom), len(replay_odom)],
        "odometry_identical": live_odom == replay_odom,
        "odometry_first_mismatch": _first_mismatch(live_odom, replay_odom),
        "maps": [len(live_maps), len(replay_maps)],
        "maps_identical": live_maps == replay_maps,
        "mapped": [rec["workers"][SONAR_MAP].verdicts.get("mapped", 0),
                   rep["workers"][SONAR_MAP].verdicts.get("mapped", 0)],
        "grid_cells": int(live_grid.size),
        "grid_observed": int(rec["workers"][SONAR_MAP].grid.observed().sum()),
        "grid_cells_differing": int(np.count_nonzero(differ)),
        "grid_max_difference": float(np.abs(live_grid.astype(np.float64)
                                            - replay_grid.astype(np.float64)).max()),
        "wall_s": [rec["wall_s"], rep["wall_s"]],
        "startup_s": rec["startup_s"], "replay_settled_s": rep["settled_s"],
        "max_late_s": rep["max_late_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="live run recorded [s] (default %(default)s)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="replay speed factor (default %(default)s)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    r = run(args.seconds, args.rate)
    if args.json:
        print(json.dumps(r))
        return
    print(f"replay of the built-in robot: {r['seconds']:.0f} s live (odometry and sonar_map "
          f"workers, recorder on their session), replayed at rate {r['rate']:g} to fresh "
          "workers")
    print(f"messages recorded: {r['recorded']} ({r['recorded_inputs']} worker inputs, "
          f"{r['recorded_outputs']} worker outputs); recorder drops {r['recorder_dropped']}; "
          f"played {r['played']}")
    print(f"{'':30s}{'live':>12s}{'replay':>12s}")

    def row(label: str, pair: list, fmt: str = "d") -> None:
        print(f"{label:30s}{pair[0]:>12{fmt}}{pair[1]:>12{fmt}}")

    for name in (ODOMETRY, SONAR_MAP):
        row(f"{name} inputs handled", r["inputs"][name])
        row(f"{name} inputs dropped", r["dropped"][name])
    row("odometry messages", r["odometry"])
    row("sonar maps published", r["maps"])
    row("sonar readings mapped", r["mapped"])
    row("wall time [s]", r["wall_s"], ".1f")
    mismatch = r["odometry_first_mismatch"]
    print(f"odometry identical: {'yes' if r['odometry_identical'] else 'NO'} "
          f"({r['odometry'][0]} vs {r['odometry'][1]} messages, first mismatch: "
          f"{'none' if mismatch is None else f'message {mismatch}'})")
    print(f"final sonar grid identical: {'yes' if r['grid_cells_differing'] == 0 else 'NO'} "
          f"({r['grid_cells_differing']} of {r['grid_cells']} cells differing, "
          f"{r['grid_observed']} observed; max |difference| {r['grid_max_difference']:g} "
          f"log-odds); published maps identical: {'yes' if r['maps_identical'] else 'NO'}")
    print(f"live: {r['startup_s']:.1f} s from the daemon's start to the first input, then "
          f"{r['wall_s'][0]:.1f} s recorded; replay: {r['wall_s'][1]:.1f} s playing (at most "
          f"{r['max_late_s'] * 1e3:.1f} ms behind the recorded timing), "
          f"{r['replay_settled_s']:.1f} s until the workers handled the last input")


if __name__ == "__main__":
    main()
