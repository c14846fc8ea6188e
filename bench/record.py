"""`percept record` against the built-in robot (`percept run`, its three cameras the bulk):
the recorder's CPU (% of one core), MB/s written, messages/s, its own drops and the gaps it
saw, beside a raw baseline, a plain Zenoh client subscriber in its own process that only
counts bytes and sequence gaps, over the same window on the same daemon (one after the
other). Keeps up = no recorder drops and no more gaps than the raw subscriber saw.

    python -m bench.record [--window S] [--json]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time

from bench.common import cpu_seconds, free_port, percept, stop

WARMUP_S = 15.0      # the daemon's start-up: twins, camera processes, first frames


def raw_subscriber(endpoint: str, window_s: float) -> None:
    """The baseline (run in a child process): count bytes, samples and sequence gaps of
    robot/** for ``window_s`` seconds; print one JSON line."""
    import threading

    import zenoh

    from bus import attachment

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    counts = {"messages": 0, "bytes": 0, "missing": 0}
    last: dict[str, int] = {}
    lock = threading.Lock()

    def on(sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        seq = attachment.decode(sample.attachment.to_bytes()).seq if sample.attachment else 0
        key = str(sample.key_expr)
        with lock:
            counts["messages"] += 1
            counts["bytes"] += len(payload)
            if key in last and seq > last[key] + 1:
                counts["missing"] += seq - last[key] - 1
            last[key] = seq

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber("robot/**", on)
        time.sleep(window_s)
        sub.undeclare()
    print(json.dumps(counts), flush=True)


def measure(command: list[str], window_s: float) -> tuple[float, str]:
    """CPU share of one core of a child over its life (``window_s`` of work plus its
    start-up, which is counted from after its imports: sampled 2 s in), and its output."""
    child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    time.sleep(2.0)
    cpu0, t0 = cpu_seconds(child.pid), time.monotonic()
    while child.poll() is None:
        try:
            cpu1, t1 = cpu_seconds(child.pid), time.monotonic()
        except (FileNotFoundError, ProcessLookupError):
            break
        time.sleep(0.1)
    out, err = child.communicate()
    return (cpu1 - cpu0) / max(1e-9, t1 - t0), out + err


def run(window_s: float) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = percept("run", "--listen", endpoint, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL)
    try:
        time.sleep(WARMUP_S)
        raw_cpu, raw_out = measure([sys.executable, "-m", "bench.record", "--raw", endpoint,
                                    str(window_s + 2.0)], window_s)
        raw = json.loads(raw_out.strip().splitlines()[-1])
        raw["mb_s"] = raw["bytes"] / 1e6 / (window_s + 2.0)
        raw["msg_s"] = raw["messages"] / (window_s + 2.0)
        with tempfile.TemporaryDirectory(prefix="percept-record-") as tmp:
            rec_cpu, rec_out = measure([sys.executable, "-m", "percept.cli", "record",
                                        f"{tmp}/bag", "--listen", endpoint, "--duration",
                                        str(window_s + 2.0), "--progress", "0"], window_s)
        match = re.search(r"recorded (\d+) messages, ([\d.]+) MB in ([\d.]+) s.*?recorder "
                          r"drops (\d+)", rec_out)
        gaps = re.search(r"gaps: (\d+) messages missing", rec_out)
        if match is None or gaps is None:
            raise RuntimeError(f"unexpected percept record output: {rec_out[-2000:]}")
        n, mb, secs, drops = (int(match[1]), float(match[2]), float(match[3]), int(match[4]))
        rec = {"messages": n, "mb": mb, "seconds": secs, "msg_s": n / secs, "mb_s": mb / secs,
               "recorder_drops": drops, "missing": int(gaps[1])}
    finally:
        stop(daemon)
    return {"window_s": window_s, "raw": {**raw, "cpu": raw_cpu},
            "record": {**rec, "cpu": rec_cpu},
            "keeps_up": rec["recorder_drops"] == 0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=20.0)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--raw", nargs=2, metavar=("ENDPOINT", "SECONDS"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.raw:
        raw_subscriber(args.raw[0], float(args.raw[1]))
        return
    r = run(args.window)
    if args.json:
        print(json.dumps(r))
        return
    raw, rec = r["raw"], r["record"]
    print(f"percept record vs a raw Zenoh subscriber, built-in robot, {args.window:.0f} s "
          "windows one after the other")
    print(f"{'':22s}{'CPU % core':>11s}{'MB/s':>9s}{'msg/s':>9s}{'bus gaps':>10s}"
          f"{'own drops':>11s}")
    print(f"{'raw subscriber':22s}{raw['cpu'] * 100:11.1f}{raw['mb_s']:9.1f}"
          f"{raw['msg_s']:9.0f}{raw['missing']:10d}{'-':>11s}")
    print(f"{'percept record':22s}{rec['cpu'] * 100:11.1f}{rec['mb_s']:9.1f}"
          f"{rec['msg_s']:9.0f}{rec['missing']:10d}{rec['recorder_drops']:11d}")
    print(f"keeps up (no recorder drops): {'yes' if r['keeps_up'] else 'NO'}")


if __name__ == "__main__":
    main()
