"""``percept list`` and ``percept hz``: the figures from known arrivals, and both commands over
an in-process daemon with a SICK twin."""

from __future__ import annotations

import json
import math
import re
import textwrap

import pytest

from bus import attachment
from percept import cli
from percept import config as config_mod
from percept.commands.hz import SeqTracker, StreamStats, format_rates
from percept.commands.list import publisher_of
from percept.robot import robot_daemon
from tests.conftest import free_port, wait_for


def test_sequence_gaps_are_counted_and_restarts_are_not_gaps():
    seq = SeqTracker()
    assert [seq.offer(n) for n in (1, 2, 5, 6, 10)] == [0, 0, 2, 0, 3]
    assert seq.missing == 5
    assert seq.offer(1) == 0 and seq.restarts == 1          # a publisher started again
    assert seq.offer(2) == 0 and seq.missing == 5


def test_rates_from_known_arrivals():
    stats = StreamStats("robot/x/y/scan", window=100)
    t = 0
    for period_ms, seq in zip((0, 100, 100, 200, 100), (1, 2, 3, 5, 6), strict=True):
        t += period_ms * 1_000_000
        stats.add(t, seq)
    r = stats.rates()
    periods = [0.1, 0.1, 0.2, 0.1]
    mean = sum(periods) / 4
    assert r.rate_hz == pytest.approx(1 / mean)
    assert (r.min_s, r.max_s) == pytest.approx((0.1, 0.2))
    assert r.std_s == pytest.approx(math.sqrt(sum((p - mean) ** 2 for p in periods) / 4))
    assert (r.samples, r.missing, r.window) == (5, 1, 5)
    assert "average rate 8.000 Hz" in format_rates(r) and "missing 1" in format_rates(r)


def test_the_window_keeps_the_last_arrivals():
    stats = StreamStats("k", window=3)
    for i, t in enumerate((0, 1_000_000_000, 1_100_000_000, 1_200_000_000)):
        stats.add(t, i + 1)
    r = stats.rates()
    assert r.window == 3 and r.samples == 4 and r.rate_hz == pytest.approx(10.0)


def test_publisher_from_the_key():
    assert publisher_of("robot/sick_lms/lidar/scan", "robot") == "lidar"
    assert publisher_of("robot/processing/laser/lidar/walls", "robot") == "worker laser"
    assert publisher_of("robot/sim/ground_truth/odom", "robot") == "simulation"
    assert publisher_of("other/sick_lms/lidar/scan", "robot") == ""
    # a prefix of several chunks ([bus] allows one)
    assert publisher_of("fleet/r2/sick_lms/lidar/scan", "fleet/r2") == "lidar"
    assert publisher_of("fleet/r2/processing/laser/lidar/walls", "fleet/r2") == "worker laser"


@pytest.fixture
def lidar(tmp_path, monkeypatch):
    """A daemon with a streaming SICK twin; yields (config path, prefix)."""
    monkeypatch.setattr(cli, "_install_signals", lambda stop: None)   # pytest keeps SIGINT
    path = tmp_path / "robot.toml"
    prefix = f"h{free_port()}"
    path.write_text(textwrap.dedent(f"""
        [bus]
        prefix = "{prefix}"
        listen = ["tcp/127.0.0.1:{free_port()}"]
        [sim]
        link_dir = "{tmp_path / 'links'}"
        speed_m_s = 0.0
        [[device]]
        name = "lidar"
        kind = "sick_lms"
        twin = true
        twin_boot_s = 0.1
        resolution_deg = 1.0
    """))
    daemon = robot_daemon(config_mod.load(str(path)))
    daemon.start()
    try:
        wait_for(lambda: daemon.devices["lidar"].state == "STREAMING", 30, "the scanner")
        yield str(path), prefix
    finally:
        daemon.shutdown()


def _run(*argv):
    args = cli.build_parser().parse_args(list(argv))
    return args.func(args)


def test_list_names_the_scan_its_type_publisher_and_the_daemon(lidar, capsys):
    path, prefix = lidar
    assert _run("list", "--config", path, "--timeout", "2", "--json") == 0
    listing = json.loads(capsys.readouterr().out)
    streams = {s["key"]: s for s in listing["streams"]}
    scan_key = f"{prefix}/sick_lms/lidar/scan"
    scan = streams[scan_key]
    assert scan["type"] == "sensor_msgs/msg/LaserScan"
    assert scan["publisher"] == "lidar (STREAMING)"
    assert scan["source"] == attachment.gid_for(scan_key).hex()[:8]
    assert scan["samples"] >= 1
    queryables = {q["key"] for q in listing["queryables"]}
    assert f"{prefix}/daemon/status" in queryables
    assert f"{prefix}/sick_lms/lidar" in listing["liveliness"]
    # the table: a header and the same row
    assert _run("list", "--config", path, "--timeout", "1") == 0
    text = capsys.readouterr().out
    assert text.splitlines()[0].split() == ["KEY", "TYPE", "RATE", "SAMPLES", "MISSING",
                                            "PUBLISHER", "GID"]
    assert re.search(rf"^{scan_key}\s+sensor_msgs/msg/LaserScan\s", text, re.M)


def test_hz_reports_the_scan_rate_every_second(lidar, capsys):
    path, prefix = lidar
    assert _run("hz", f"{prefix}/sick_lms/*/scan", "--config", path, "--count", "2",
                "--timeout", "20") == 0
    lines = capsys.readouterr().out.splitlines()
    pattern = re.compile(rf"^{prefix}/sick_lms/lidar/scan: average rate ([\d.]+) Hz  "
                         r"min [\d.]+ s  max [\d.]+ s  std dev [\d.]+ s  window \d+  "
                         r"samples (\d+)  missing (\d+)$")
    matches = [pattern.match(line) for line in lines]
    assert len(lines) == 2 and all(matches)
    assert float(matches[-1].group(1)) > 0
    assert int(matches[-1].group(2)) >= int(matches[0].group(2))


def test_hz_refuses_a_bad_ros_topic(capsys, monkeypatch):
    monkeypatch.setattr(cli, "_install_signals", lambda stop: None)
    assert _run("hz", "ros2:not-a-topic", "--timeout", "1") == 2
