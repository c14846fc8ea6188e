"""``percept``: run the daemon, serve twins, echo streams, ask the daemon's status.

    percept run    [--config FILE] [--duration SECONDS] [--listen EP] [--workers]
    percept sim    [--config FILE]
    percept echo   KEYEXPR [--count N] [--json] [--config FILE] [--timeout SECONDS]
    percept status [--config FILE] [--json] [--timeout SECONDS]
    percept worker NAME [--config FILE] [--duration SECONDS]
    percept --version

Exit status: 0 on success and clean shutdown, 1 on a runtime failure (bus could not open,
no reply), 2 on a bad command line or config. ``--help`` is plain text (:data:`DESCRIPTION`
and each option's help), not this docstring.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

from acquisition.console import format_status, setup_logging
from acquisition.errors import AcquisitionError, ConfigError
from percept import config as config_mod

log = logging.getLogger("percept")

DESCRIPTION = """\
percept: sensor acquisition daemon. Drivers for sonars, laser scanners, PSD and infrared
rangers, CAN encoders and analog cameras publish their measurements on a Zenoh bus, as ROS 2
messages; every device can be a protocol-faithful twin instead (the built-in simulated robot,
used when no --config is given, is all twins)."""

EPILOG = """\
Exit status: 0 on success and clean shutdown (also after Ctrl-C), 1 on a runtime failure
(the bus could not open, no daemon answered), 2 on a bad command line or config.
Run 'percept COMMAND --help' for a command's options."""


def version() -> str:
    """The installed package's version; from pyproject.toml in a source tree that is not
    installed; "unknown" without either."""
    try:
        return importlib.metadata.version("percept")
    except importlib.metadata.PackageNotFoundError:
        pass
    import tomllib

    pyproject = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                             "pyproject.toml")
    try:
        with open(pyproject, "rb") as file:
            return str(tomllib.load(file)["project"]["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "unknown"


def _setup_logging(verbose: bool) -> None:
    setup_logging(verbose)


def _load(path: str | None, listen: str | None = None) -> config_mod.Config:
    """The config file (or the built-in robot), with ``--listen`` overriding [bus] listen."""
    config = config_mod.load(path) if path else config_mod.load_default()
    if listen:
        bus = dataclasses.replace(config.bus, listen=(listen,))
        config = dataclasses.replace(config, bus=bus)
    return config


def _install_signals(stop: threading.Event) -> None:
    def on_stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGTERM, on_stop)


# --- run ------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    from acquisition.daemon import Daemon
    from bus.sdnotify import Notifier
    from percept.robot import robot_daemon

    config = _load(args.config, args.listen)
    notifier = Notifier()
    stop = threading.Event()
    current: list[Daemon] = []

    def on_stop(signum: int, frame: object) -> None:
        stop.set()
        for daemon in current:
            daemon.stop_event.set()

    def on_reload(signum: int, frame: object) -> None:
        for daemon in current:
            daemon.reload_requested.set()

    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGHUP, on_reload)
    # --duration counts from the first ready moment (every device up, or the ready
    # timeout), so start-up does not eat into it; a reload keeps that deadline
    deadline: float | None = None
    while True:
        daemon = robot_daemon(config, notifier)
        current[:] = [daemon]
        children = None
        try:
            daemon.start()
            if args.workers and config.workers:
                from percept.worker_processes import WorkerProcesses

                children = WorkerProcesses(config, args.config, args.listen,
                                           verbose=args.verbose)
                children.start()
                daemon.tick_hooks.append(children.poll)
            if deadline is None:
                daemon.run(args.duration)
            else:
                daemon.run(deadline=deadline)
        finally:
            if args.duration is not None and deadline is None and daemon.ready_at is not None:
                deadline = daemon.ready_at + args.duration
            reloading = daemon.reload_requested.is_set() and not stop.is_set()
            if reloading:
                notifier.notify(RELOADING=1, MONOTONIC_USEC=time.monotonic_ns() // 1000)
            else:
                notifier.stopping()
            if children is not None:
                children.stop()
            daemon.shutdown()
        if not reloading:
            return 0
        if args.config:
            try:
                config = _load(args.config, args.listen)
                log.info("reloaded %s", args.config)
            except ConfigError as exc:
                log.error("reload refused, keeping the running config: %s", exc)


# --- sim ------------------------------------------------------------------------------
def cmd_sim(args: argparse.Namespace) -> int:
    from acquisition.threads import prompt_thread_handoff
    from sims.twins import TwinSet

    config = _load(args.config)
    twins = TwinSet(config)
    stop = threading.Event()
    _install_signals(stop)
    prompt_thread_handoff()
    twins.start()
    try:
        for entry in twins.describe():
            print(json.dumps(entry), flush=True)
        if not twins.handles:
            log.warning("no device in %s has twin = true: nothing to serve", config.path)
        control = threading.Thread(target=_sim_control, args=(twins, stop), daemon=True)
        control.start()
        while not stop.wait(0.5):
            pass
    finally:
        twins.close()
    return 0


def _sim_control(twins: Any, stop: threading.Event) -> None:
    """Fault injection from stdin, one JSON object a line, e.g.
    ``{"name": "sonar_front", "fault": "unplug"}``; faults: unplug, replug, silence (with
    ``seconds``), power_cycle (scanners), stray, drop_cr, truncate, garbage, bad_crc, nak,
    drop_reply (with ``count``); converter twins: stuck_channel, unplug_channel, clear (with
    ``channel``), nack (``count``), hang, remove_device, restore_device. Answers on stdout."""
    for line in sys.stdin:
        if stop.is_set():
            return
        try:
            request = json.loads(line)
            handle = twins.by_device[request["name"]]
            fault = request["fault"]
            twin = handle.twin
            if fault == "unplug":
                twin.unplug(request.get("replug_after_s"))
            elif fault == "replug":
                twin.replug()
            elif fault == "silence":
                twin.silence(float(request.get("seconds", 1.0)))
            elif fault == "power_cycle" and hasattr(twin, "power_cycle"):
                twin.power_cycle()
            elif hasattr(twin, "fault"):
                twin.fault(fault, request)   # converter twins: channel and bus faults
            else:
                twin.faults.inject(fault, int(request.get("count", 1)))
            print(json.dumps({"ok": True, **request}), flush=True)
        except (ValueError, KeyError, TypeError) as exc:
            print(json.dumps({"ok": False, "error": str(exc)}), flush=True)


# --- echo -----------------------------------------------------------------------------
def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "inf", "-inf", "nan": REP 117 values JSON cannot carry
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    return value


def _summary(plain: dict[str, Any]) -> str:
    parts = []
    for name, value in plain.items():
        if name == "header":
            continue
        if isinstance(value, float):
            parts.append(f"{name}={value:.4g}")
        elif isinstance(value, list) and len(value) > 8:
            parts.append(f"{name}=[{len(value)} items]")
        else:
            parts.append(f"{name}={value}")
    return " ".join(parts)


def describe_sample(sample: Any, gaps: dict[str, Any] | None = None) -> dict[str, Any]:
    """A received sample as plain data: key, seq, stamps, type and the decoded message.

    With ``gaps`` (per key, a :class:`percept.commands.hz.SeqTracker`, filled as keys come),
    ``gap``: the number of samples missing just before this one on its key (0: none)."""
    from bus import attachment, messages

    out: dict[str, Any] = {"key": str(sample.key_expr), "receive_ns": time.time_ns()}
    if sample.attachment is not None:
        try:
            att = attachment.decode(sample.attachment.to_bytes())
            out.update(seq=att.seq, time_ns=att.time_ns, source=att.gid.hex())
        except ValueError:
            out["attachment"] = "undecodable"
    if gaps is not None and "seq" in out:
        from percept.commands.hz import SeqTracker

        out["gap"] = gaps.setdefault(out["key"], SeqTracker()).offer(out["seq"])
    msgtype = messages.msgtype_of(sample.encoding, out["key"])
    out["type"] = msgtype or str(sample.encoding)
    payload = sample.payload.to_bytes()
    if msgtype is not None:
        try:
            out["message"] = messages.to_plain(messages.deserialize(payload, msgtype))
        except Exception as exc:  # untrusted bytes
            out["error"] = f"cannot decode as {msgtype}: {exc}"
    else:
        try:
            out["message"] = json.loads(payload)
        except ValueError:
            out["payload_hex"] = payload[:64].hex()
    return out


def cmd_echo(args: argparse.Namespace) -> int:
    import queue

    from bus.ros2 import input_key
    from bus.session import open_session

    config = _load(args.config, args.listen)
    try:
        keyexpr = input_key(args.keyexpr, config.bus.ros2.domain_id)   # ros2:/topic
    except ValueError as exc:
        print(f"percept echo: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    _install_signals(stop)
    samples: queue.Queue[Any] = queue.Queue(maxsize=10000)
    received = 0
    gaps: dict[str, Any] = {}     # per key, its sequence numbers' tracker
    with open_session(config.bus, as_tool=True, wait_s=args.timeout, stop=stop) as session:
        dropped = [0]

        def enqueue(sample: Any) -> None:  # on Zenoh's thread: never block it
            try:
                samples.put_nowait(sample)
            except queue.Full:
                dropped[0] += 1

        subscriber = session.declare_subscriber(keyexpr, enqueue)
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        try:
            while not stop.is_set() and (args.count is None or received < args.count):
                if deadline is not None and time.monotonic() > deadline:
                    break
                try:
                    sample = samples.get(timeout=0.2)
                except queue.Empty:
                    continue
                info = describe_sample(sample, gaps)
                received += 1
                if args.json:
                    print(json.dumps(_json_safe(info)), flush=True)
                else:
                    stamp = ""
                    header = info.get("message", {}).get("header") if isinstance(
                        info.get("message"), dict) else None
                    if header:
                        stamp = f" t={header['stamp']['sec']}.{header['stamp']['nanosec']:09d}"
                    body = (_summary(info["message"]) if isinstance(info.get("message"), dict)
                            else info.get("error") or info.get("payload_hex", ""))
                    gap = f" GAP {info['gap']} missing" if info.get("gap") else ""
                    print(f"{info['key']} #{info.get('seq', '?')}{gap}{stamp} {body}",
                          flush=True)
        finally:
            subscriber.undeclare()
    if dropped[0]:
        print(f"percept echo: {dropped[0]} samples dropped (output too slow)", file=sys.stderr)
    if args.count is not None and received < args.count:
        print(f"percept echo: received {received} of {args.count} samples", file=sys.stderr)
        return 1
    return 0


# --- status ---------------------------------------------------------------------------
def cmd_status(args: argparse.Namespace) -> int:
    from bus.session import open_session

    config = _load(args.config, args.listen)
    key = f"{config.bus.prefix}/daemon/status"
    replies = []
    with open_session(config.bus, as_tool=True, wait_s=args.timeout) as session:
        for reply in session.get(key, timeout=args.timeout):
            if reply.ok is not None:
                replies.append(json.loads(reply.ok.payload.to_bytes()))
    if not replies:
        print(f"percept status: no daemon answered on {key} "
              f"(connect {', '.join(config.bus.listen)})", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(replies[0] if len(replies) == 1 else replies))
        return 0
    for status in replies:
        print("\n".join(format_status(status)))
    return 0


# --- worker ---------------------------------------------------------------------------
def cmd_worker(args: argparse.Namespace) -> int:
    """Run one worker; SIGHUP (systemctl reload) restarts it with the config read again.

    Started by ``percept run --workers`` (:mod:`percept.worker_processes`), the worker
    finds SIGINT blocked: a Ctrl-C at the terminal reaches the whole process group, and the
    daemon stops its workers itself (SIGTERM), so the worker ignores SIGINT then."""
    from processing.runner import run_worker

    supervised = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, ())
    if supervised:
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # drops one that came during start-up
        signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT,))
    config = _load(args.config, args.listen)
    done = threading.Event()
    while True:
        stop = threading.Event()
        reload = threading.Event()

        def on_stop(signum: int, frame: object, stop: threading.Event = stop) -> None:
            done.set()
            stop.set()

        def on_reload(signum: int, frame: object, stop: threading.Event = stop,
                      reload: threading.Event = reload) -> None:
            reload.set()
            stop.set()

        if not supervised:
            signal.signal(signal.SIGINT, on_stop)
        signal.signal(signal.SIGTERM, on_stop)
        signal.signal(signal.SIGHUP, on_reload)
        status = run_worker(args.name, config, config.workers, stop, args.duration)
        if done.is_set() or not reload.is_set() or status != 0:
            return status
        try:
            config = _load(args.config, args.listen)
        except ConfigError as exc:
            log.error("reload refused, keeping the running config: %s", exc)


CONFIG_HELP = "TOML config (default: the built-in simulated robot)"
CONNECT_CONFIG_HELP = ("config whose [bus] to connect to (default: the built-in robot's, "
                       "i.e. a daemon started without --config)")


def _add_listen(parser: argparse.ArgumentParser, tool: bool = True) -> None:
    parser.add_argument("--listen", metavar="ENDPOINT",
                        help=("the daemon's Zenoh endpoint to connect to, overriding [bus] "
                              "listen, e.g. tcp/127.0.0.1:7448" if tool else
                              "Zenoh endpoint to listen on, overriding [bus] listen, e.g. "
                              "tcp/127.0.0.1:7448"))


def _add_connect(parser: argparse.ArgumentParser) -> None:
    """``--config`` and ``--listen`` of a command that connects to a running daemon."""
    parser.add_argument("--config", metavar="FILE", help=CONNECT_CONFIG_HELP)
    _add_listen(parser)


def _add_verbose(parser: argparse.ArgumentParser, suppress: bool) -> None:
    # on the main parser and on each command (`percept run -v`); a command's copy defaults
    # to SUPPRESS so it does not reset a -v given before the command
    parser.add_argument("-v", "--verbose", action="store_true",
                        default=argparse.SUPPRESS if suppress else False,
                        help="percept's debug messages, and third-party libraries' "
                             "(canopen, python-can, ...) info messages; without it they show "
                             "warnings only")


def _command(sub: Any, name: str, summary: str, description: str) -> argparse.ArgumentParser:
    parser = sub.add_parser(name, help=summary, description=description,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_verbose(parser, suppress=True)
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="percept", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_verbose(parser, suppress=False)
    parser.add_argument("--version", action="version", version=f"percept {version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                title="commands")

    run = _command(sub, "run", "run the acquisition daemon", """\
Run the acquisition daemon: open every device of the config, publish its measurements on
the bus, reconnect what fails. Without --config, the built-in simulated robot: every device
a twin started by the daemon, with an embedded Zenoh router. Ctrl-C or SIGTERM stop it
cleanly (exit 0); SIGHUP reloads the config. On the console: a ready line once every device
is up, then a summary line every 30 s.""")
    run.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    run.add_argument("--duration", type=float, metavar="S",
                     help="stop S seconds after the daemon is ready (every device streaming or "
                          "failed its first attempt, at the latest 10 s after the devices were "
                          "opened: the moment systemd is told READY=1); start-up does not "
                          "count")
    run.add_argument("--workers", action="store_true",
                     help="also run the config's [[worker]]s, each in its own process")
    _add_listen(run, tool=False)
    run.set_defaults(func=cmd_run)

    sim = _command(sub, "sim", "serve only the twins, as devices a daemon can open", """\
Serve only the twins of the config, as devices a daemon on this machine opens like
hardware. Prints one JSON line per twin (name, kind, port), then reads fault injections as
JSON lines on stdin, e.g. {"name": "sonar_front", "fault": "unplug"}.""")
    sim.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    sim.set_defaults(func=cmd_sim)

    echo = _command(sub, "echo", "print decoded samples from the bus", """\
Subscribe to a key expression on the daemon's bus and print each sample decoded, one line
each. A gap in a key's sequence numbers (samples dropped on the way, or never received) is
flagged on the next sample's line: 'GAP 3 missing' (--json: "gap": 3).""")
    echo.add_argument("keyexpr", help="Zenoh key expression, e.g. 'robot/**', or a ROS 2 "
                      "topic as ros2:/sonar_front/range (its rmw_zenoh key, any type)")
    echo.add_argument("--count", type=int, metavar="N",
                      help="exit after N samples (exit 1 if fewer came before --timeout)")
    echo.add_argument("--json", action="store_true",
                      help="one JSON object per sample (infinities as \"inf\", \"-inf\", "
                           "\"nan\")")
    echo.add_argument("--timeout", type=float, metavar="S",
                      help="give up after S seconds (default: wait for the daemon and print "
                           "until interrupted)")
    _add_connect(echo)
    echo.set_defaults(func=cmd_echo)

    status = _command(sub, "status", "ask the running daemon for every device's state", """\
Ask the running daemon for every device's state: connected, measured and nominal rate,
frames good and bad, drops, reconnects, age of the last measurement, last error.""")
    status.add_argument("--json", action="store_true",
                        help="print the daemon's reply as JSON (every field, e.g. rate_hz and "
                             "nominal_hz) instead of the table")
    status.add_argument("--timeout", type=float, default=3.0, metavar="S",
                        help="seconds to wait for the daemon to connect and answer "
                             "(default: %(default)s)")
    _add_connect(status)
    status.set_defaults(func=cmd_status)

    worker = _command(sub, "worker", "run a processing worker on the bus", """\
Run one processing worker as a Zenoh client of the daemon. SIGHUP re-reads the config.""")
    worker.add_argument("name", help="a [[worker]] name of the config, or a worker kind")
    worker.add_argument("--config", metavar="FILE",
                        help="config with the [[worker]] and the [bus] to connect to "
                             "(default: the built-in robot's)")
    worker.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds (default: run until stopped)")
    _add_listen(worker)
    worker.set_defaults(func=cmd_worker)

    from percept.commands import register_all  # record, play, view, list, hz, ...

    register_all(sub, SimpleNamespace(command=_command, add_listen=_add_listen,
                                      add_connect=_add_connect, load=_load,
                                      install_signals=_install_signals,
                                      CONFIG_HELP=CONFIG_HELP))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _setup_logging(args.verbose)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"percept: config error: {exc}", file=sys.stderr)
        return 2
    except AcquisitionError as exc:
        print(f"percept: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Ctrl-C before the command took SIGINT over (while it loads): a clean stop as well
        return 0


if __name__ == "__main__":
    sys.exit(main())
