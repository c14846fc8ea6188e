"""percept record and play over twins: bags rosbags and the mcap package read, gaps, splits,
a full disk, Ctrl-C, and a replay that republishes the same bytes and attachments."""

from __future__ import annotations

import errno
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from acquisition.config import parse
from bus import attachment, messages
from bus.session import StreamPublisher, open_session
from percept.bag.player import Player, bag_files
from percept.bag.recorder import Recorder, format_summary
from percept.bag.writer import RawFile
from percept.robot import robot_daemon
from tests.conftest import free_port, wait_for

ROOT = Path(__file__).resolve().parents[2]
CAMERA = {"name": "cam", "kind": "framegrabber", "twin": True, "mount": [0.1, 0.0, 0.0],
          "twin_snr_db": 0.0}
SONAR = {"name": "sonar", "kind": "maxbotix", "model": "HRLV", "twin": True,
         "mount": [0.2, 0.0, 0.0]}
LIDAR = {"name": "lidar", "kind": "sick_lms", "twin": True, "twin_boot_s": 0.1,
         "mount": [0.0, 0.0, 0.0], "resolution_deg": 1.0}
CAPACITY = 3_000_000    # the simulated disk of the disk-full recording [bytes]


class SmallDisk(RawFile):
    """A file on a disk of CAPACITY bytes: a write past it fails with ENOSPC after writing
    what fits, as a full filesystem does."""

    def write(self, data):
        room = CAPACITY - self.tell()
        view = memoryview(data).cast("B")
        if len(view) > room:
            self.file.write(view[:max(0, room)])
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(view)


def reader_counts(path):
    with AnyReader([Path(path)]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}, reader.message_count


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A sonar, a SICK LMS and a camera twin recorded three ways at once: one bag, split by
    2 MB, and onto a 3 MB disk; plus a test stream with a gap (seqs 1-4, 7-10)."""
    tmp = tmp_path_factory.mktemp("rec")
    config = parse({"bus": {"prefix": f"r{free_port()}",
                            "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                    "sim": {"link_dir": str(tmp / "links"), "speed_m_s": 0.2},
                    "device": [SONAR, LIDAR, CAMERA]}, str(tmp / "inline.toml"))
    prefix = config.bus.prefix
    daemon = robot_daemon(config)
    daemon.start()
    session = open_session(config.bus, as_tool=True, wait_s=20)
    keys = [f"{prefix}/**"]
    plain = Recorder(session, tmp / "bag", keys, prefix, config.bus.ros2)
    split = Recorder(session, tmp / "split", keys, prefix, max_bytes=2_000_000)
    full = Recorder(session, tmp / "full", keys, prefix, open_file=SmallDisk)
    recorders = (plain, split, full)
    for r in recorders:
        r.start()

    def streaming():
        return all(d.state == "STREAMING" for d in daemon.devices.values())

    wait_for(streaming, 30, "the devices to stream")
    fake = StreamPublisher(session, f"{prefix}/maxbotix/fake/range", messages.RANGE,
                           congestion_control=zenoh.CongestionControl.BLOCK)  # all 8 arrive
    Range = messages.Range
    for i in range(1, 11):
        if i in (5, 6):
            fake.seq += 1          # a message lost on the bus: its number never arrives
            continue
        fake.publish(Range(header=messages.header(1_000_000_000 * i, "fake"), radiation_type=0,
                           field_of_view=0.5, min_range=0.3, max_range=5.0, range=1.0,
                           variance=0.0), 1_000_000_000 * i)

    def enough():
        counts: dict[str, int] = {}
        for s in plain.streams.values():
            counts[s.msgtype] = counts.get(s.msgtype, 0) + s.messages
        return (counts.get(messages.RANGE, 0) >= 30 and counts.get(messages.LASER_SCAN, 0) >= 30
                and counts.get(messages.IMAGE, 0) >= 20 and full.finished.is_set()
                and plain.streams.get(f"{prefix}/maxbotix/fake/range", None) is not None
                and plain.streams[f"{prefix}/maxbotix/fake/range"].messages == 8)

    try:
        wait_for(enough, 60, "ranges, scans and images recorded, the small disk full")
    finally:
        for r in recorders:
            r.stop()
        fake.close()
        session.close()
        daemon.shutdown()
    yield config, tmp, plain, split, full


def test_the_bag_opens_with_rosbags_and_mcap(recorded):
    config, tmp, plain, _, _ = recorded
    bag = tmp / "bag"
    assert sorted(p.name for p in bag.iterdir()) == ["bag.mcap", "gaps.json", "metadata.yaml"]
    assert plain.dropped == 0 and plain.error is None
    with AnyReader([bag]) as reader:     # its typestore from the definitions in the bag
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/sonar/range"] == messages.RANGE
        assert types["/lidar/scan"] == messages.LASER_SCAN
        assert types["/cam/image"] == messages.IMAGE
        assert types["/cam/frame_info"] == messages.FRAME_INFO          # percept_msgs
        assert types[f"/{config.bus.prefix}/maxbotix/sonar/diagnostics"] == \
            messages.DIAGNOSTIC_ARRAY
        stamps: dict[str, list[int]] = {}
        for connection, timestamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            if hasattr(message, "header") and connection.topic != "/cam/frame_info":
                # log time = acquisition time = the header stamp
                assert messages.stamp_ns(message.header) == timestamp
            stamps.setdefault(connection.topic, []).append(timestamp)
        assert reader.message_count == plain.messages
    # the devices' periods from the stamps: never shorter than the device's own (stamps are
    # acquisition times, not arrival bursts); longer only when a machine too busy holds the
    # twins back (seen at 3 CPU hogs beside two test processes), so that bound is loose
    for topic, period in (("/sonar/range", 0.1), ("/lidar/scan", 1 / 75), ("/cam/image", 0.04)):
        times = stamps[topic]
        median = statistics.median(b - a for a, b in zip(times, times[1:], strict=False))
        assert 0.8 * period <= median / 1e9 <= 3 * period, (topic, median)
    with open(bag / "bag.mcap", "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "ros2msg" and schema.data
            assert channel.message_encoding == "cdr"
            assert channel.metadata["percept_key"].startswith(config.bus.prefix + "/")
            assert bytes.fromhex(channel.metadata["percept_gid"]) == attachment.gid_for(
                channel.metadata["percept_key"])
        frame_info = next(s for s in summary.schemas.values() if s.name == messages.FRAME_INFO)
        assert "builtin_interfaces/Time end_of_frame" in frame_info.data.decode()
        last: dict[int, int] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            assert message.publish_time >= message.log_time      # received after measured
            assert message.sequence > last.get(channel.id, 0)
            last[channel.id] = message.sequence


def test_gaps_are_counted_in_gaps_json_and_the_summary(recorded):
    config, tmp, plain, _, _ = recorded
    report = json.loads((tmp / "bag" / "gaps.json").read_text())
    fake = report["topics"]["/fake/range"]
    assert fake["key"] == f"{config.bus.prefix}/maxbotix/fake/range"
    assert (fake["messages"], fake["first_seq"], fake["last_seq"]) == (8, 1, 10)
    assert (fake["missing"], fake["gaps"], fake["recorder_dropped"]) == (2, [[5, 6]], 0)
    assert report["missing"] == sum(t["missing"] for t in report["topics"].values())
    from ruamel.yaml import YAML  # rosbags' own YAML library

    metadata = YAML(typ="safe").load((tmp / "bag" / "metadata.yaml").read_text())
    custom = metadata["rosbag2_bagfile_information"]["custom_data"]
    assert json.loads(custom["percept.gaps"])["/fake/range"]["missing"] == 2
    assert json.loads(custom["percept.keys"])["/fake/range"] == fake["key"]
    lines = format_summary(plain, 3.0)
    assert any(line.startswith("  /fake/range: 8 messages") and "missing 2" in line
               for line in lines)


def test_split_by_max_bytes(recorded):
    _, tmp, plain, split, _ = recorded
    bags = split.bags
    assert len(bags) >= 3 and [b.name for b in bags] == [f"split_{i}" for i in range(len(bags))]
    total = 0
    for bag in bags:
        assert (bag / f"{bag.name}.mcap").stat().st_size <= 2_000_000 + 50_000   # + summary
        _, count = reader_counts(bag)
        total += count
    assert total == split.messages and split.dropped == 0
    files = bag_files(tmp / "split")
    assert files == [b / f"{b.name}.mcap" for b in bags]


def test_a_full_disk_closes_the_bag_readable(recorded):
    _, tmp, _, _, full = recorded
    assert full.finished.is_set() and "no space" in (full.error or "").lower()
    size = (tmp / "full" / "full.mcap").stat().st_size
    assert size <= CAPACITY
    topics, count = reader_counts(tmp / "full")
    assert count > 0 and count == full.messages - full.lost
    with open(tmp / "full" / "full.mcap", "rb") as handle:
        assert sum(1 for _ in make_reader(handle).iter_messages()) == count


def _collector(session, key):
    got: list[tuple[str, bytes, str, bytes | None]] = []
    lock = threading.Lock()

    def on(sample):
        att = sample.attachment
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding),
                        None if att is None else att.to_bytes()))

    return got, session.declare_subscriber(key, on)


def _bag_messages(path):
    out = []
    for file in bag_files(path):
        with open(file, "rb") as handle:
            reader = make_reader(handle)
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                out.append((channel.metadata["percept_key"], message.data, schema.name,
                            message.sequence, message.log_time, message.publish_time))
    return out


def _player_bus(prefix):
    bus = parse({"bus": {"prefix": prefix, "listen": [f"tcp/127.0.0.1:{free_port()}"]}},
                "inline").bus
    return bus, open_session(bus)


def test_play_republishes_the_same_bytes_encodings_and_attachments(recorded):
    config, tmp, _, _, _ = recorded
    bus, session = _player_bus(config.bus.prefix)
    client = open_session(bus, as_tool=True, wait_s=20)
    try:
        player = Player(session, tmp / "bag", rate=4.0, prefix=bus.prefix)
        got, sub = _collector(client, f"{bus.prefix}/**")
        wait_for(player.matched, 10, "the subscriber to match")
        stats = player.run()
        recorded_messages = _bag_messages(tmp / "bag")
        wait_for(lambda: len(got) >= len(recorded_messages), 30, "every message played")
        sub.undeclare()
        player.close()
    finally:
        client.close()
        session.close()
    assert stats.messages == len(recorded_messages) == len(got)
    by_key: dict[str, list] = {}
    for item in got:
        by_key.setdefault(item[0], []).append(item)
    for key, payload, msgtype, seq, log_time, _ in recorded_messages:
        played_key, played, encoding, att = by_key[key].pop(0)   # per key, in order
        assert played == payload and encoding == f"application/cdr;{msgtype}"
        decoded = attachment.decode(att)
        assert (decoded.seq, decoded.time_ns, decoded.gid) == (seq, log_time,
                                                               attachment.gid_for(key))


class FakeClock:
    """A clock moved only by the player's waits."""

    def __init__(self):
        self.now = 100.0
        self.puts: list[float] = []

    def __call__(self):
        return self.now

    def wait(self, seconds):
        self.now += seconds
        return False


@pytest.mark.parametrize("rate", [1.0, 2.5])
def test_play_timing_is_the_receive_timing_over_rate(recorded, rate):
    config, tmp, _, _, _ = recorded
    bus, session = _player_bus(config.bus.prefix)
    clock = FakeClock()
    try:
        player = Player(session, tmp / "bag", rate=rate, prefix=bus.prefix, clock=clock,
                        wait=clock.wait, keyexprs=[f"{bus.prefix}/sick_lms/**"])
        put = player._put

        def timed_put(stream, message, seq):
            clock.puts.append(clock.now)
            put(stream, message, seq)

        player._put = timed_put
        player.run()
        player.close()
    finally:
        session.close()
    received = [m[5] for m in _bag_messages(tmp / "bag") if "/sick_lms/" in m[0]]
    assert len(clock.puts) == len(received) > 10
    for at, recv in zip(clock.puts, received, strict=True):
        assert at - clock.puts[0] == pytest.approx((recv - received[0]) / 1e9 / rate, abs=1e-6)


def test_play_renumbers_with_renumber(recorded):
    config, tmp, _, _, _ = recorded
    bus, session = _player_bus(config.bus.prefix)
    client = open_session(bus, as_tool=True, wait_s=20)
    key = f"{bus.prefix}/maxbotix/fake/range"
    try:
        seqs = {}
        for renumber in (False, True):
            player = Player(session, tmp / "bag", rate=50.0, renumber=renumber, keyexprs=[key],
                            prefix=bus.prefix)
            got, sub = _collector(client, key)
            wait_for(player.matched, 10, "the subscriber to match")
            player.run()
            wait_for(lambda got=got: len(got) >= 8, 10, "the fake stream played")
            sub.undeclare()
            player.close()
            seqs[renumber] = [attachment.decode(g[3]).seq for g in got]
    finally:
        client.close()
        session.close()
    assert seqs[False] == [1, 2, 3, 4, 7, 8, 9, 10]
    assert seqs[True] == list(range(1, 9))


def _percept(*args, **kwargs):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "percept.cli", *args], cwd=ROOT, env=env,
                            **kwargs)


def test_ctrl_c_leaves_a_readable_bag_and_play_from_the_command_line(tmp_path):
    config = parse({"bus": {"prefix": f"c{free_port()}",
                            "listen": [f"tcp/127.0.0.1:{free_port()}"]},
                    "sim": {"link_dir": str(tmp_path / "links")}, "device": [SONAR]},
                   str(tmp_path / "inline.toml"))
    daemon = robot_daemon(config)
    daemon.start()
    endpoint = config.bus.listen[0]
    bag = tmp_path / "ctrl_c"
    try:
        recorder = _percept("record", str(bag), f"{config.bus.prefix}/**", "--listen", endpoint,
                            "--progress", "0.2",
                            stderr=subprocess.PIPE, text=True)
        assert recorder.stderr is not None
        for line in recorder.stderr:        # progress lines: wait for some messages
            rate = re.match(r"record +[\d.]+ s: +([\d.]+) msg/s", line)
            if rate and float(rate.group(1)) > 0:
                break
        recorder.send_signal(signal.SIGINT)
        rest = recorder.stderr.read()
        recorder.stderr.close()
        assert recorder.wait(timeout=30) == 0, rest
        assert "recorded" in rest and "recorder drops 0" in rest
    finally:
        daemon.shutdown()
    topics, count = reader_counts(bag)
    # no --config: the built-in prefix, so this daemon's keys keep their own names
    assert count > 0 and topics[f"/{config.bus.prefix}/maxbotix/sonar/range"] > 0
    # and played by the command, to a subscriber it waits for
    listen = f"tcp/127.0.0.1:{free_port()}"
    player = _percept("play", str(bag), "--listen", listen, "--rate", "20",
                      "--wait-for-subscriber", "20", stderr=subprocess.PIPE, text=True)
    try:
        bus = parse({"bus": {"prefix": config.bus.prefix, "listen": [listen]}}, "inline").bus
        client = open_session(bus, as_tool=True, wait_s=20)
        got, sub = _collector(client, f"{bus.prefix}/**")
        _, err = player.communicate(timeout=60)
        assert player.returncode == 0, err
        wait_for(lambda: len(got) >= count, 10, "the bag's messages")
        sub.undeclare()
        client.close()
    finally:
        if player.poll() is None:
            player.kill()
    assert len(got) == count and f"played {count} messages" in err
