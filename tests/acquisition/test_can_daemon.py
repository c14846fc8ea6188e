"""Raw-frame CAN encoders through the daemon against their node twins: wheel angles that
agree with the world, and the faults of figure 8.4's discs."""

from __future__ import annotations

import math
import threading

import pytest

from acquisition.config import ConfigError, parse
from bus import messages
from tests.acquisition.conftest import Collector
from tests.conftest import free_port, wait_for
from tests.encoder_devices import LEFT, RIGHT


def config(tmp_path, *devices):
    data = {"bus": {"prefix": f"c{free_port()}", "listen": [f"tcp/127.0.0.1:{free_port()}"]},
            "sim": {"link_dir": str(tmp_path / "links"), "speed_m_s": 0.5},
            "device": list(devices)}
    return parse(data, str(tmp_path / "inline.toml"))


def measured(daemon, device, reading):
    """The wheel's angle [rad] when its node read the frame ``reading`` came from (the node
    twin lists what it sent: over a virtual channel a stamp is the receive time, late by
    however busy the machine was), and that instant [mono ns]."""
    from acquisition.registry import get_kind

    twin = daemon.twins.by_device[device].twin
    codec = get_kind("can_encoder").codec(daemon.config.device(device))
    at = twin.nodes[device].measured_at(reading.raw, codec.decode)
    assert at is not None, "a reading of no frame sent"
    assert reading.receive_mono_ns >= at
    wheel = daemon.config.device(device).params["wheel"]
    return twin.wheels.revolutions(wheel, at) * math.tau, at


def test_wheel_encoders_agree_with_the_world(tmp_path, daemon_and_client):
    cfg = config(tmp_path, LEFT, RIGHT)
    daemon, client = daemon_and_client(cfg)
    prefix = cfg.bus.prefix
    joints = {n: Collector(client, f"{prefix}/can_encoder/{n}/joint_state", messages.JOINT_STATE)
              for n in ("left", "right")}
    status = Collector(client, f"{prefix}/can_encoder/left/status", messages.ENCODER_STATUS)
    wait_for(lambda: all(len(c.snapshot()) >= 150 for c in joints.values()), 15, "joints")
    for name, collector in joints.items():
        message = collector.snapshot()[-1]
        assert list(message.name) == [f"{name}_wheel"]
        assert message.velocity[0] > 0          # the robot drives forward
        # the wheel's angle when its node read the frame, to 3 counts
        per_count = math.tau / (4096 if name == "left" else 8192)
        value = daemon.devices[name].last_value
        angle, _ = measured(daemon, name, value)
        assert value.position_rad == pytest.approx(angle, abs=3 * per_count)
    last = status.snapshot()[-1]
    assert last.counts_per_rev == 4096 and last.status == 0 and last.raw == last.counts % 65536


def _session(tmp_path, **params):
    from acquisition.kind import SessionContext
    from acquisition.registry import get_kind

    device = config(tmp_path, {**LEFT, "interface": "virtual", "channel": f"s{free_port()}",
                               "twin": False, **params}).devices[0]
    kind = get_kind("can_encoder")
    session = kind.build_session([device], "", SessionContext(lambda n: (lambda: 20.0),
                                                              threading.Event()))
    return device, kind, session


def _send_and_read(session, node, layout, values, batch=1):
    import can

    readings = []
    for start in range(0, len(values), batch):
        for value in values[start:start + batch]:
            node.send(can.Message(arbitration_id=0x181, is_extended_id=False,
                                  data=layout.insert(value)))
        expected = min(start + batch, len(values))
        tries = 0
        while len(readings) < expected and tries < 50:
            readings += [m.value for m in session.poll()]
            tries += 1
    return readings


def test_quadrature_counter_unwraps_across_16_bits(tmp_path):
    import can

    device, kind, session = _session(tmp_path)
    node = can.Bus(interface="virtual", channel=device.params["channel"])
    try:
        session.open()
        values = [(65500 + 7 * i) % 65536 for i in range(30)]   # through 65535 -> 0
        readings = _send_and_read(session, node, kind.layout(device), values)
        counts = [r.counts for r in readings]
        assert counts == [65500 + 7 * i for i in range(30)]     # continuous, past 65536
        assert readings[-1].wraps == 1 and readings[-1].raw < 200
        down = _send_and_read(session, node, kind.layout(device),
                              [(values[-1] - 9 * i) % 65536 for i in range(1, 30)])
        assert down[-1].counts == counts[-1] - 9 * 29 and down[-1].wraps == 2   # and back
    finally:
        session.close()
        node.shutdown()


def test_frames_read_in_one_batch_keep_velocity_and_rising_stamps(tmp_path):
    import can

    # frames every 1 ms, read four at a time (one receive time a batch, 4 ms apart)
    device, kind, session = _session(tmp_path, period_s=0.001)
    layout = kind.layout(device)
    readings = []
    for i in range(40):
        receive = 1_000_000_000 + (i // 4) * 4_000_000
        message = can.Message(arbitration_id=0x181, is_extended_id=False,
                              data=layout.insert(40 * i))
        readings.append(session._decode(message, receive).value)
    stamps = [r.stamp_mono_ns for r in readings]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    # 40 counts a millisecond of 4096 a turn: 61.4 rad/s, taken over whole batches
    expected = 40 * 1000 * 2 * 3.141592653589793 / 4096
    assert all(r.velocity_rad_s == pytest.approx(expected, rel=0.01) for r in readings[4:])


def test_resync_only_when_the_rejected_frames_agree(tmp_path):
    import can

    device, kind, session = _session(tmp_path)
    node = can.Bus(interface="virtual", channel=device.params["channel"])
    layout = kind.layout(device)
    try:
        session.open()
        base = _send_and_read(session, node, layout, [1000, 1010, 1020])
        assert base[-1].counts == 1020
        # three wild reads that disagree with each other: all rejected, position held
        wild = _send_and_read(session, node, layout, [30000, 9000, 50000])
        assert all(r.status == 1 and r.counts == 1020 for r in wild)
        # then the shaft really is elsewhere: three agreeing reads resynchronise
        moved = _send_and_read(session, node, layout, [20000, 20010, 20020, 20030])
        assert [r.status for r in moved] == [1, 1, 0, 0] and moved[-1].counts == 20030
        # and the jump check is back in force at once
        glitch = _send_and_read(session, node, layout, [20030 + 3000])
        assert glitch[0].status == 1
    finally:
        session.close()
        node.shutdown()


@pytest.mark.parametrize("code", ["binary", "gray"])
def test_code_boundary_reads_binary_jumps_are_rejected_gray_is_one_step(tmp_path, code):
    """The disc sits on the half-turn boundary (0 1111 1111 1111 -> 1 0000 0000 0000) and is
    read with some rings switched and others not: binary can read anything, Gray one step."""
    import can

    from acquisition.kind import SessionContext
    from acquisition.registry import get_kind
    from sims.encoder_disc import AbsoluteDisc

    device = config(tmp_path, {**RIGHT, "code": code, "interface": "virtual",
                               "channel": f"b{free_port()}", "twin": False}).devices[0]
    kind = get_kind("can_encoder")
    session = kind.build_session([device], "", SessionContext(lambda n: (lambda: 20.0),
                                                              threading.Event()))
    node = can.Bus(interface="virtual", channel=device.params["channel"])
    disc = AbsoluteDisc(13, 12, gray=code == "gray", seed=4)
    layout = kind.layout(device)
    readings = []
    try:
        session.open()
        boundary = 0.5                       # revolutions: position 4096
        for i in range(200):
            # every other read is taken on the boundary; the clean ones read 4095 or 4096
            clean = disc.code(boundary + (1e-6 if i % 4 else -1e-6))
            word = clean if i < 5 or i % 2 else disc.code_on_boundary(boundary)
            node.send(can.Message(arbitration_id=0x182, is_extended_id=False,
                                  data=layout.insert(word)))
            deadline_reads = 0
            while len(readings) <= i and deadline_reads < 50:
                readings += [m.value for m in session.poll()]
                deadline_reads += 1
        published = [r.counts for r in readings if r.status == 0]
        assert published, "nothing accepted"
        jumps = session.stats("right").extra["jumps"]
        max_step = session.encoders[0x182].max_step
        if code == "gray":
            assert all(4095 <= c <= 4096 for c in published), "Gray: more than one step off"
            assert jumps == 0
        else:
            # binary reads anything; what is further than the shaft can turn is caught, what
            # is nearer cannot be told from motion (why discs are Gray-coded)
            assert all(abs(c - 4096) <= max_step for c in published)
            assert jumps > 10
            assert any(abs(c - 4096) > 1 for c in published)
    finally:
        session.close()
        node.shutdown()


def test_a_skipped_count_stays_and_lost_frames_do_not_move_the_wheel(tmp_path, daemon_and_client):
    cfg = config(tmp_path, {**LEFT, "twin_drop_rate": 0.3})
    daemon, client = daemon_and_client(cfg)
    device = daemon.devices["left"]
    wait_for(lambda: device.published >= 40, 10, "readings")
    twin = daemon.twins.by_device["left"].twin
    twin.fault("skip", {"count": 5})
    published = device.published
    wait_for(lambda: device.published >= published + 20, 10, "readings after the skip")
    value = device.last_value
    angle, _ = measured(daemon, "left", value)
    per_count = math.tau / 4096
    assert value.position_rad == pytest.approx(angle - 5 * per_count, abs=3 * per_count)
    assert device.snapshot()["missed"] > 0        # the lost frames are counted as gaps


def test_silent_node_goes_stale_and_comes_back(tmp_path, daemon_and_client):
    cfg = config(tmp_path, {**LEFT, "stale_timeout_s": 0.2})
    daemon, client = daemon_and_client(cfg)
    device = daemon.devices["left"]
    wait_for(lambda: device.state == "STREAMING", 10, "streaming")
    daemon.twins.by_device["left"].twin.fault("silence", {"seconds": 1.0})
    wait_for(lambda: device.state == "STALE", 5, "STALE")
    wait_for(lambda: device.state == "STREAMING", 10, "streaming again")


@pytest.mark.parametrize(("change", "key"), [
    ({"code": "gray", "width": 2}, "width"),
    ({"can_id": 0x800}, "can_id"),
    ({"twin": False}, "channel"),
])
def test_bad_encoder_config_names_the_key(tmp_path, change, key):
    with pytest.raises(ConfigError) as caught:
        config(tmp_path, {**LEFT, **change})
    assert caught.value.key == key


def test_two_encoders_with_one_id_are_refused(tmp_path):
    with pytest.raises(ConfigError) as caught:
        config(tmp_path, LEFT, {**RIGHT, "can_id": 0x181})
    assert caught.value.device == "right" and "already used" in str(caught.value)


def test_adapter_timestamps_is_one_setting_per_bus_and_reaches_the_session(tmp_path,
                                                                          monkeypatch):
    from acquisition.kind import SessionContext
    from acquisition.kinds import can as can_kind
    from acquisition.registry import get_kind

    with pytest.raises(ConfigError) as caught:
        config(tmp_path, {**LEFT, "interface": "slcan"},
               {**RIGHT, "interface": "slcan", "adapter_timestamps": False})
    assert caught.value.device == "right" and caught.value.key == "adapter_timestamps"
    with pytest.raises(ConfigError) as caught:
        config(tmp_path, {**LEFT, "adapter_timestamps": 1})
    assert caught.value.key == "adapter_timestamps"
    # on separate buses each has its own; the default is on
    cfg = config(tmp_path, {**LEFT, "interface": "slcan", "channel": "/dev/ttyACM0",
                            "twin": False},
                 {**RIGHT, "interface": "slcan", "channel": "/dev/ttyACM1", "twin": False,
                  "adapter_timestamps": False})
    opened = []

    def open_bus(settings, **kwargs):
        opened.append(settings)
        raise RuntimeError("not opened in this test")

    monkeypatch.setattr(can_kind, "open_bus", open_bus)
    kind = get_kind("can_encoder")
    for device in cfg.devices:
        session = kind.build_session([device], "", SessionContext(lambda n: (lambda: 20.0),
                                                                  threading.Event()))
        with pytest.raises(RuntimeError):
            session.open()
    assert [s.adapter_timestamps for s in opened] == [True, False]


def test_encoders_over_an_slcan_adapter_survive_bus_off_and_unplug(tmp_path, daemon_and_client):
    slcan = {"interface": "slcan", "reconnect_min_s": 0.05, "reconnect_max_s": 0.3,
             "stale_timeout_s": 0.3, "reopen_after_s": 0.3}
    cfg = config(tmp_path, {**LEFT, **slcan}, {**RIGHT, **slcan})
    daemon, client = daemon_and_client(cfg)
    prefix = cfg.bus.prefix
    joints = Collector(client, f"{prefix}/can_encoder/right/joint_state", messages.JOINT_STATE)
    left = daemon.devices["left"]
    wait_for(lambda: len(joints.snapshot()) >= 50 and left.published >= 100, 15,
             "both encoders through the adapter")
    value = daemon.devices["right"].last_value
    angle, at = measured(daemon, "right", value)
    assert value.position_rad == pytest.approx(angle, abs=3 * math.tau / 8192)
    # stamped from the adapter's reception: when the node sent it, to the adapter's tick and
    # the estimate of its clock (tests/drivers/test_can_adapter_stamps.py)
    assert abs(value.stamp_mono_ns - at) < 4e6
    twin = daemon.twins.by_device["left"].twin
    twin.fault("bus_off", {"seconds": 1.0})
    wait_for(lambda: left.state == "STALE" or left.state == "BACKOFF", 5, "silence noticed")
    wait_for(lambda: left.state == "STREAMING", 10, "streaming after bus-off")
    twin.unplug(replug_after_s=0.5)
    wait_for(lambda: left.state in ("BACKOFF", "STALE"), 5, "the adapter's loss noticed")
    wait_for(lambda: left.state == "STREAMING" and left.reconnects >= 1, 15,
             "streaming after the replug")
