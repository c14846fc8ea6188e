"""``percept echo`` flags a gap in a key's sequence numbers on the next sample, per key."""

from __future__ import annotations

import json
import threading

import pytest
import zenoh

from bus import messages
from bus.session import StreamPublisher, open_session
from percept import cli
from percept import config as config_mod
from tests.conftest import free_port, wait_for


@pytest.fixture
def bus(monkeypatch):
    """A router session on a free port (the test's publishers) and its config."""
    monkeypatch.setattr(cli, "_install_signals", lambda stop: None)   # pytest keeps SIGINT
    config = config_mod.parse({"bus": {"prefix": f"g{free_port()}",
                                       "listen": [f"tcp/127.0.0.1:{free_port()}"]}}, "inline")
    session = open_session(config.bus)
    yield config, session
    session.close()


def _temperature(value):
    return messages.Temperature(header=messages.header(1_000, "t"), temperature=value,
                                variance=0.0)


def _echo(config, session, extra, publish):
    """Run echo for 6 samples of ``<prefix>/**`` while ``publish(a, b)`` sends them."""
    prefix = config.bus.prefix
    # BLOCK: the burst of six must all arrive (DROP may lose an express sample when Zenoh's
    # sender thread is held back by a busy machine and the link's queue is full)
    a = StreamPublisher(session, f"{prefix}/t/a/temperature", messages.TEMPERATURE,
                        congestion_control=zenoh.CongestionControl.BLOCK)
    b = StreamPublisher(session, f"{prefix}/t/b/temperature", messages.TEMPERATURE,
                        congestion_control=zenoh.CongestionControl.BLOCK)
    args = cli.build_parser().parse_args(["echo", f"{prefix}/t/**", "--count", "6",
                                          "--timeout", "20", "--listen",
                                          config.bus.listen[0], *extra])
    status = []
    runner = threading.Thread(target=lambda: status.append(args.func(args)))
    runner.start()
    wait_for(lambda: a._publisher.matching_status.matching
             and b._publisher.matching_status.matching, 20,
             "echo to subscribe")
    publish(a, b)
    runner.join(timeout=30)
    a.close()
    b.close()
    assert status == [0]


def _publish_with_gap(a, b):
    a.publish(_temperature(1.0), 1_000)      # a: 1, 2, then 6 (3, 4, 5 missing)
    b.publish(_temperature(1.0), 1_000)      # b: 1, 2, 3 (none missing)
    a.publish(_temperature(2.0), 1_000)
    b.publish(_temperature(2.0), 1_000)
    a.seq += 3
    a.publish(_temperature(6.0), 1_000)
    b.publish(_temperature(3.0), 1_000)


def test_json_lines_carry_the_gap_per_key(bus, capsys):
    config, session = bus
    _echo(config, session, ["--json"], _publish_with_gap)
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    by_key = {}
    for line in lines:
        by_key.setdefault(line["key"].split("/")[2], []).append((line["seq"], line["gap"]))
    assert by_key == {"a": [(1, 0), (2, 0), (6, 3)], "b": [(1, 0), (2, 0), (3, 0)]}


def test_text_lines_mark_the_gap(bus, capsys):
    config, session = bus
    _echo(config, session, [], _publish_with_gap)
    lines = capsys.readouterr().out.splitlines()
    flagged = [line for line in lines if "GAP" in line]
    assert len(flagged) == 1
    assert "/t/a/temperature #6 GAP 3 missing" in flagged[0]
    assert len(lines) == 6
