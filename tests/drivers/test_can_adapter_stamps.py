"""Adapter timestamps over slcan, through the real adapter twin on a pty: the open sequence,
frames stamped one by one when a late daemon thread reads them in one batch (raw-frame and
CANopen sessions), and an adapter that refuses Z1."""

from __future__ import annotations

import logging
import math
import statistics
import threading
import time
import uuid

import can
import pytest

from drivers.can import bus as can_bus
from drivers.can.bus import BufferedSlcanBus, CanSettings, frame_tick, frame_wire_ns, open_bus
from drivers.can.raw_frame import RawEncoderCodec, RawLayout
from drivers.can.raw_session import RawEncoder, RawEncoderSession
from sims.can_time import bus_timestamp
from sims.encoder_disc import QuadratureDisc
from sims.pty_line import PtyLine
from sims.raw_encoder_twin import RawEncoderTwin
from sims.slcan_adapter import SlcanAdapter
from tests.conftest import wait_for

RATE = 5.0           # rev/s: the twins' shafts turn at a constant rate from T0
COUNTS = 4096        # X4 counts a turn (1024 lines)
PERIOD = 0.01
# two adapter stamps (whole ms of a crystal 80 ppm fast, mapped back by the driver's estimate)
# of frames measured some time apart are that far apart to within a tick, and the bus time of
# a frame from another node that one of them may have waited behind
TICK_NS = 1_050_000 + frame_wire_ns(8, False, 500_000)


class Closer:
    def __init__(self, close) -> None:
        self.close = close


@pytest.fixture
def rig(tmp_path):
    """An adapter twin (a drifting crystal, its ms counter just before the wrap) and what
    the test adds behind it; closed in reverse order."""
    made: list = []
    channel = f"stamps-{uuid.uuid4().hex[:8]}"
    link = str(tmp_path / "can0")

    def adapter(**kwargs) -> SlcanAdapter:
        kwargs = {"clock_drift_ppm": 80.0, "clock_start_ms": 59_700.0, **kwargs}
        made.append(SlcanAdapter(PtyLine(link), channel, **kwargs))
        made[-1].start()
        return made[-1]

    def keep(thing):
        made.append(thing)
        return thing

    def keep_bus(bus: can.BusABC) -> can.BusABC:
        keep(Closer(bus.shutdown))
        return bus

    keep.bus = keep_bus

    yield adapter, keep, channel, link
    for thing in reversed(made):
        thing.close()


def raw_nodes(keep, channel, t0_ns):
    """Two raw X4 nodes at 100 Hz whose counter says when each frame was measured."""
    def shaft(mono_ns: int) -> float:
        return RATE * (mono_ns - t0_ns) / 1e9

    for can_id in (0x181, 0x182):
        keep(RawEncoderTwin(f"n{can_id:x}", channel, RawLayout(can_id),
                            QuadratureDisc(1024, 32), shaft, PERIOD)).start()


def raw_session(link, adapter_timestamps=True):
    encoders = [RawEncoder(f"n{i:x}", f"n{i:x}", RawLayout(i), RawEncoderCodec("quadrature", 32),
                           COUNTS, 100_000, latency_s=0.0005, period_s=PERIOD)
                for i in (0x181, 0x182)]
    settings = CanSettings("slcan", link, 500_000, adapter_timestamps=adapter_timestamps)
    return RawEncoderSession(lambda **kwargs: open_bus(settings, **kwargs), encoders)


def measured_at(t0_ns: int, raw: int) -> float:
    """The instant a node measured ``raw`` counts (to a count: 49 us)."""
    return t0_ns + raw / (COUNTS * RATE) * 1e9


def test_frame_ticks_and_wire_times():
    assert frame_tick(b"t1812BEEF1A2B") == 0x1A2B
    assert frame_tick(b"t1812BEEF") == -1                 # no stamp
    assert frame_tick(b"T000001814E803000012AB") == 0x12AB
    assert frame_tick(b"r1234EA5F") == 59_999 and frame_tick(b"r1234EA60") == -1   # < 60000
    assert frame_tick(b"t1812BEEF 1_2") == -1 and frame_tick(b"t1812BEEF+12A") == -1
    assert frame_tick(b"z") == -1 and frame_tick(b"") == -1
    # 8 bytes at 500 kbit/s: (34 + 64) bits with stuffing + 10: ~236 us; extended ~280 us
    assert frame_wire_ns(8, False, 500_000) == pytest.approx(235_600, abs=1)
    assert frame_wire_ns(8, True, 500_000) > frame_wire_ns(8, False, 500_000)
    assert frame_wire_ns(8, False, None) == 0


def test_z1_goes_while_closed_before_the_bitrate_and_open(rig):
    adapter, keep, channel, link = rig
    twin = adapter()
    bus = keep.bus(BufferedSlcanBus(channel=link, bitrate=500_000, sleep_after_open=0,
                                    adapter_timestamps=True))
    assert bus.timestamps == "on" and bus.stamping
    wait_for(lambda: len(twin.commands) >= 7, 2.0, "the open sequence")
    # V after Z1: its answer marks Z1's reply (a stray CR from an earlier C cannot pass)
    assert list(twin.commands) == [b"C", b"Z1", b"V", b"S6", b"", b"O", b"O"]
    wait_for(lambda: twin.is_open, 2.0, "the adapter open")
    assert twin.timestamps


def test_without_adapter_timestamps_python_cans_sequence_is_unchanged(rig):
    adapter, keep, channel, link = rig
    twin = adapter()
    bus = keep.bus(BufferedSlcanBus(channel=link, bitrate=500_000, sleep_after_open=0))
    wait_for(lambda: len(twin.commands) >= 5, 2.0, "the open sequence")
    assert list(twin.commands) == [b"C", b"S6", b"", b"O", b"O"]
    assert bus.timestamps == "off" and not bus.stamping


@pytest.mark.parametrize(("bitrate", "command"), [(800_000, b"S7"), (1_000_000, b"S8")])
def test_the_lawicel_bitrate_commands_open_the_adapter(rig, bitrate, command):
    """800 kbit/s is Lawicel's S7 (python-can alone maps 750 kbit/s there and refuses 800 k);
    the twin adapter opens at the rate the command names, and a rate with no Sn is refused."""
    adapter, keep, channel, link = rig
    twin = adapter()
    bus = keep.bus(BufferedSlcanBus(channel=link, bitrate=bitrate, sleep_after_open=0))
    wait_for(lambda: twin.is_open, 2.0, "the adapter open")
    assert list(twin.commands)[:3] == [b"C", command, b""]
    assert twin.bitrate == bitrate and bus.bitrate == bitrate
    with pytest.raises(ValueError, match="no Sn command"):
        bus.set_bitrate(750_000)


def test_a_late_reader_gets_each_frame_its_own_stamp(rig):
    """The daemon thread reads only when several frames of each encoder wait in the port:
    with adapter stamps each frame keeps its instant, a period after the last (receive-time
    stamps would be 1 ns apart), and the counts agree with the stamps."""
    adapter, keep, channel, link = rig
    twin = adapter()
    t0 = time.monotonic_ns()
    raw_nodes(keep, channel, t0)
    session = keep(raw_session(link))
    session.open()
    assert session.bus.stamping
    # a prompt reader first (the estimate learns the offset from the fastest frames) ...
    prompt: list = []
    wait_for(lambda: prompt.extend(m.value for m in session.poll()) or len(prompt) >= 150,
             10, "frames read at once")
    # ... then a late one: four frames of each encoder pile up before every read
    late, pairs = [], []
    idle = threading.Event()
    for _ in range(12):
        sent = twin.frames_to_client
        while twin.frames_to_client < sent + 8:
            idle.wait(0.002)
        batch = [m.value for m in session.poll()]
        for joint in ("n181", "n182"):
            mine = [r for r in batch if r.joint == joint]
            pairs += zip(mine, mine[1:], strict=False)
        late += batch
    assert len(pairs) >= 30
    # each frame stamped as far after the one before as it was measured after it (a period,
    # whenever the node's thread was on time), to the adapter's millisecond (was: 1 ns)
    for a, b in pairs:
        apart = measured_at(t0, b.raw) - measured_at(t0, a.raw)
        assert abs((b.stamp_mono_ns - a.stamp_mono_ns) - apart) < TICK_NS, (a, b)
    assert sum(measured_at(t0, b.raw) - measured_at(t0, a.raw) for a, b in pairs) > \
        len(pairs) / 2 * PERIOD * 1e9
    errors = [r.stamp_mono_ns - measured_at(t0, r.raw) for r in late]
    # within the adapter's resolution of when the node measured (receive time: 10-40 ms)
    assert statistics.median(abs(e) for e in errors) < 1.5e6
    assert max(abs(e) for e in errors) < 4e6
    assert session.bus.clock.resets == 0    # the wrap 0.3 s in was no jump


def test_an_adapter_that_refuses_z1_falls_back_to_receive_times(rig, caplog):
    adapter, keep, channel, link = rig
    twin = adapter(timestamps_supported=False)
    t0 = time.monotonic_ns()
    raw_nodes(keep, channel, t0)
    can_bus._refusals_logged.discard(link)
    with caplog.at_level(logging.WARNING, logger="drivers.can.bus"):
        for _ in range(2):   # a reconnect: said once
            session = keep(raw_session(link))
            session.open()
            assert session.bus.timestamps == "refused" and not session.bus.stamping
            session.close()
    assert [r.message for r in caplog.records].count(
        f"{link}: the adapter refused Z1 (no receive timestamps): stamping frames at their "
        "receive time") == 1
    session.open()
    wait_for(lambda: twin.is_open, 2.0, "the adapter open")
    assert not twin.timestamps
    readings: list = []
    wait_for(lambda: readings.extend(m.value for m in session.poll()) or len(readings) >= 10,
             5, "frames")
    idle = threading.Event()
    sent = twin.frames_to_client
    while twin.frames_to_client < sent + 8:
        idle.wait(0.002)
    batch = [m.value for m in session.poll() if m.value.joint == "n181"]
    # the old stamps: the read's receive time minus latency_s, rising by 1 ns
    assert len(batch) >= 3
    first = batch[0].stamp_mono_ns
    assert [r.stamp_mono_ns for r in batch] == [first + i for i in range(len(batch))]
    assert first <= batch[0].receive_mono_ns - 500_000


def test_python_cans_reader_gives_the_adapters_reception_as_the_timestamp(rig):
    """The CANopen path (python-can's recv, a Message each): Message.timestamp (epoch s) is
    the adapter's reception; messages a late reader takes in one read keep their own."""
    adapter, keep, channel, link = rig
    twin = adapter()
    bus = keep.bus(BufferedSlcanBus(channel=link, bitrate=500_000, sleep_after_open=0,
                                    adapter_timestamps=True))
    # a node that stamps its frames with when it sent them, as the node twins do
    node = keep.bus(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True))
    # python-can sends the open sequence without waiting for replies: a frame on the bus
    # before the adapter has taken "O" is dropped, as a closed adapter drops it
    wait_for(lambda: twin.is_open, 2.0, "the adapter open")

    def send(k: int) -> int:
        at = time.monotonic_ns()
        node.send(can.Message(arbitration_id=0x185, is_extended_id=False, data=bytes([k] * 8),
                              timestamp=bus_timestamp(at)))
        return at

    for k in range(30):    # read at once: the estimate learns the offset
        send(k)
        assert bus.recv(1.0) is not None
    sent = []
    for k in range(5):     # then five, each after the last reached the port, read late
        delivered = twin.frames_to_client
        sent.append(send(k))
        wait_for(lambda d=delivered: twin.frames_to_client > d, 2.0, "the frame")
    messages = [bus.recv(1.0) for _ in range(5)]
    assert [m.data[0] for m in messages] == list(range(5))
    wire = frame_wire_ns(8, False, 500_000)
    receptions = [bus.monotonic_ns(m.timestamp) for m in messages]
    for at, reception in zip(sent, receptions, strict=True):
        # sent, then on the wire: within the adapter's millisecond (and a little) of that
        assert at - 1.5e6 < reception - wire < at + 2.5e6
    # the reader took them together; their stamps keep the spacing they were sent with
    spacing = [b - a for a, b in zip(sent, sent[1:], strict=False)]
    stamped = [b - a for a, b in zip(receptions, receptions[1:], strict=False)]
    assert all(abs(s - t) < TICK_NS for s, t in zip(spacing, stamped, strict=True))


def test_canopen_pdos_read_in_one_batch_keep_their_own_stamps(rig):
    from drivers.can.canopen_session import GENERIC_EDS, CanopenEncoder, CanopenEncoderSession
    from sims.canopen_encoder_twin import EDS_PATH, CanopenEncoderTwin

    adapter, keep, channel, link = rig
    adapter()
    t0 = time.monotonic_ns()

    def shaft(mono_ns: int) -> float:
        return 2.0 * (mono_ns - t0) / 1e9

    node = CanopenEncoderTwin(channel, 5, shaft, EDS_PATH)
    node.start()
    keep(node)
    session = CanopenEncoderSession(CanSettings("slcan", link, 500_000), [CanopenEncoder(
        "left", "left_wheel", 5, GENERIC_EDS, transmission="cyclic", period_s=PERIOD,
        heartbeat_ms=0)])
    session.open()
    keep(session)
    assert session._stamping_bus is not None
    readings: list = []
    wait_for(lambda: readings.extend(m.value for m in session.poll()) or len(readings) >= 100,
             10, "PDOs read at once")
    # hold python-can's notifier thread in a callback while five PDOs wait in the port
    hold, held = threading.Event(), threading.Event()

    def block(cob_id, data, timestamp):
        if not held.is_set():
            held.set()
            hold.wait(2.0)

    session.network.subscribe(0x185, block)
    wait_for(held.is_set, 2.0, "the notifier held")
    twin_sent = node.tpdos_sent
    wait_for(lambda: node.tpdos_sent >= twin_sent + 5, 2.0, "PDOs queued")
    hold.set()
    batch: list = []
    wait_for(lambda: batch.extend(m.value for m in session.poll()) or len(batch) >= 6, 2.0,
             "the batch")
    def measured(r):
        return t0 + r.position_rad / (math.tau * 2.0) * 1e9

    # as far apart as they were measured, to the adapter's millisecond: a period whenever
    # the node's thread was on time (receive times in the callback: tens of microseconds)
    for a, b in zip(batch[:6], batch[1:6], strict=False):
        apart = measured(b) - measured(a)
        assert abs((b.stamp_mono_ns - a.stamp_mono_ns) - apart) < TICK_NS, (a, b)
    assert measured(batch[5]) - measured(batch[0]) > 3 * PERIOD * 1e9
    for r in batch:
        assert abs(r.stamp_mono_ns - measured(r)) < 4e6
