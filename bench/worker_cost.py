"""What one message costs a worker process, stage by stage, against raw Zenoh's floor.

A publisher process (a router, like the daemon) puts a ``sensor_msgs/Range`` CDR (the
size of a sonar reading) at ``--rate`` messages/s; a subscriber process (a Zenoh client,
like a worker) receives them in each of these ways, one after the other, and its CPU (all
its threads, /proc) over the window is divided by the messages it received:

* ``ring``: a Zenoh ring channel never read (Zenoh's receive path alone, no Python);
* ``callback``: a Python callback on Zenoh's thread that does nothing (+ the GIL, pyo3);
* ``queue``: the callback appends to a deque under a Condition and a worker thread takes
  it (what :class:`processing.worker.Worker` does: + one thread hand-off);
* ``decode``: + the CDR decode (:func:`bus.messages.deserialize`);
* ``decode+put``: + a CDR encode and a put of the result (a filter's whole round).

The figures explain a worker's share of the robot: a worker that takes 200 readings a
second pays the first line 200 times a second whatever its algorithm does. CPU, not wall
time; the machine's load average is printed beside (other programs slow every line alike).
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import zenoh  # noqa: E402

from bench.common import free_port  # noqa: E402
from bus import messages  # noqa: E402

MODES = ("ring", "callback", "queue", "decode", "decode+put")
WARMUP_S = 2.0


def _config(endpoint: str, listen: bool) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        config.insert_json5("mode", '"router"')
        config.insert_json5("listen/endpoints", f'["{endpoint}"]')
    else:
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", f'["{endpoint}"]')
    return config


def publish(endpoint: str, rate_hz: float) -> None:
    """Put one Range CDR every 1/rate_hz s until killed."""
    session = zenoh.open(_config(endpoint, listen=True))
    message = messages.TYPESTORE.types[messages.RANGE](
        header=messages.header(time.time_ns(), "sonar"), radiation_type=0,
        field_of_view=0.5, min_range=0.2, max_range=6.0, range=1.5, variance=0.0)
    payload = messages.serialize(message, messages.RANGE)
    publisher = session.declare_publisher("bench/worker_cost/in")
    print("ready", flush=True)
    due = time.monotonic()
    while True:
        due += 1.0 / rate_hz
        publisher.put(payload)
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)


def subscribe(endpoint: str, mode: str, window_s: float) -> None:
    """Receive in ``mode`` for ``window_s`` after a warm-up; print CPU per message [us]."""
    session = zenoh.open(_config(endpoint, listen=False))
    received = [0]
    inbox: collections.deque = collections.deque()
    ready = threading.Condition()
    out = session.declare_publisher("bench/worker_cost/out")

    def process(sample: zenoh.Sample) -> None:
        message = messages.deserialize(sample.payload.to_bytes(), messages.RANGE)
        if mode == "decode+put":
            out.put(messages.serialize(message, messages.RANGE))

    def callback(sample: zenoh.Sample) -> None:
        received[0] += 1
        if mode == "callback":
            return
        with ready:
            inbox.append(sample)
            ready.notify()

    def consume() -> None:
        while True:
            with ready:
                if not inbox:
                    ready.wait(0.5)
                sample = inbox.popleft() if inbox else None
            if sample is not None and mode in ("decode", "decode+put"):
                process(sample)

    threading.Thread(target=consume, daemon=True).start()
    if mode == "ring":
        subscriber = session.declare_subscriber("bench/worker_cost/in",
                                                zenoh.handlers.RingChannel(1))
    else:
        subscriber = session.declare_subscriber(
            "bench/worker_cost/in", zenoh.handlers.Callback(callback, indirect=False))
    time.sleep(WARMUP_S)
    t0, w0, n0 = os.times(), time.monotonic(), received[0]
    time.sleep(window_s)
    t1, w1 = os.times(), time.monotonic()
    # a ring never read counts nothing in Python: the publisher's rate stands in
    count = None if mode == "ring" else received[0] - n0
    cpu_s = t1.user + t1.system - t0.user - t0.system
    print(f"{cpu_s} {w1 - w0} {count}", flush=True)
    del subscriber
    os._exit(0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rate", type=float, default=200.0, help="messages/s (default 200)")
    parser.add_argument("--window", type=float, default=10.0, help="seconds a mode (10)")
    parser.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--mode", choices=MODES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "pub":
        publish(args.endpoint, args.rate)
        return
    if args.role == "sub":
        subscribe(args.endpoint, args.mode, args.window)
        return
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    me = [sys.executable, "-m", "bench.worker_cost", "--endpoint", endpoint,
          "--rate", str(args.rate), "--window", str(args.window)]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    publisher = subprocess.Popen([*me, "--role", "pub"], cwd=root, stdout=subprocess.PIPE,
                                 text=True)
    try:
        publisher.stdout.readline()                      # "ready": listening
        print(f"one worker process receiving {args.rate:.0f} Range messages/s over Zenoh "
              f"(client of a router), CPU per message; load {os.getloadavg()[0]:.1f}")
        print(f"{'stage':<12} {'us/message':>11} {'share of a core':>16} {'vs raw Zenoh':>13}")
        floor = None
        for mode in MODES:
            out = subprocess.run([*me, "--role", "sub", "--mode", mode], cwd=root,
                                 capture_output=True, text=True, timeout=args.window + 60)
            cpu_s, wall_s, count = out.stdout.split()
            messages_seen = args.rate * float(wall_s) if count == "None" else int(count)
            per_message_us = float(cpu_s) / max(messages_seen, 1) * 1e6
            floor = floor or per_message_us
            print(f"{mode:<12} {per_message_us:>11.0f} {100 * float(cpu_s) / float(wall_s):>15.1f}%"
                  f" {per_message_us / floor:>12.1f}x")
    finally:
        publisher.kill()
        publisher.wait()


if __name__ == "__main__":
    main()
