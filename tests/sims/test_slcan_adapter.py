"""slcan adapter twin: python-can and canopen clients over a real pty, and the raw command set."""

from __future__ import annotations

import contextlib
import os
import re
import select
import time
import tty
import uuid

import can
import canopen
import pytest

from sims.can_time import bus_mono_s, bus_timestamp
from sims.pty_line import PtyLine
from sims.slcan_adapter import SlcanAdapter, frame_bits
from tests.conftest import wait_for


@pytest.fixture
def channel() -> str:
    return f"slcan-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def link(tmp_path) -> str:
    return str(tmp_path / "slcan0")


@pytest.fixture
def make_adapter(link, channel):
    made: list[SlcanAdapter] = []

    def make(**kwargs) -> SlcanAdapter:
        adapter = SlcanAdapter(PtyLine(link), channel, **kwargs)
        adapter.start()
        made.append(adapter)
        return adapter

    yield make
    for adapter in made:
        adapter.close()


@pytest.fixture
def adapter(make_adapter) -> SlcanAdapter:
    return make_adapter()


@pytest.fixture
def node(channel):
    """A twin node on the virtual side of the adapter."""
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    yield bus
    bus.shutdown()


def shut(client) -> None:
    """Shut a python-can slcan client down even if its port is gone (no leaked descriptor)."""
    try:
        client.shutdown()
    except can.CanOperationError:
        client.serialPortOrig.close()


@pytest.fixture
def make_client(link):
    made = []

    def make(bitrate: int = 500_000):
        client = can.Bus(interface="slcan", channel=link, bitrate=bitrate, sleep_after_open=0)
        made.append(client)
        return client

    yield make
    for client in made:
        shut(client)


class RawPort:
    """The driver's end of the pty, opened by hand: write commands, read replies."""

    def __init__(self, path: str) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.buf = bytearray()

    def send(self, data: bytes) -> None:
        os.write(self.fd, data)

    def replies(self, count: int, timeout: float = 2.0) -> list[bytes]:
        """The next ``count`` replies, each ending in CR or BELL."""
        deadline = time.monotonic() + timeout
        out: list[bytes] = []
        while len(out) < count:
            while self.buf and len(out) < count:
                ends = [i for i in (self.buf.find(b"\r"), self.buf.find(b"\a")) if i >= 0]
                if not ends:
                    break
                end = min(ends) + 1
                out.append(bytes(self.buf[:end]))
                del self.buf[:end]
            if len(out) >= count:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"got {out} of {count} replies (pending {bytes(self.buf)!r})")
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                with contextlib.suppress(BlockingIOError):
                    self.buf += os.read(self.fd, 4096)
        return out

    def ask(self, command: bytes) -> bytes:
        self.send(command)
        return self.replies(1)[0]

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def raw(adapter, link):
    port = RawPort(link)
    yield port
    port.close()


def opened(raw: RawPort, mode: bytes = b"O", bitrate: bytes = b"S6") -> None:
    assert raw.ask(bitrate + b"\r") == b"\r"
    assert raw.ask(mode + b"\r") == b"\r"


# --- python-can client ------------------------------------------------------------------
def test_python_can_client_both_directions(adapter, node, make_client):
    client = make_client()
    wait_for(lambda: len(adapter.commands) >= 5, 2.0, "python-can's open sequence")
    assert list(adapter.commands) == [b"C", b"S6", b"", b"O", b"O"]
    assert adapter.mode == "open" and adapter.bitrate == 500_000

    sent = [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02\x03"),
        can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes(range(8))),
        can.Message(arbitration_id=0x705, is_extended_id=False, is_remote_frame=True, dlc=1),
        can.Message(arbitration_id=0x18FF00AA, is_extended_id=True, is_remote_frame=True,
                    dlc=8),
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b""),
    ]
    for msg in sent:
        node.send(msg)
    for msg in sent:
        got = client.recv(2.0)
        assert got is not None, f"{msg} not forwarded"
        assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.dlc) == (
            msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc)
        if not msg.is_remote_frame:
            assert bytes(got.data) == bytes(msg.data)

    for msg in sent:
        client.send(msg)
        got = node.recv(2.0)
        assert got is not None, f"{msg} not put on the bus"
        assert (got.arbitration_id, got.is_extended_id, got.is_remote_frame, got.dlc) == (
            msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc)
        assert bytes(got.data) == bytes(msg.data)
    assert adapter.frames_from_client == len(sent)

    assert client.get_version(2.0) == (10, 13)
    assert client.get_serial_number(2.0) == "A123"
    client.shutdown()
    wait_for(lambda: adapter.mode == "closed", 2.0, "close on shutdown")
    assert adapter.commands[-1] == b"C"


# --- raw command set --------------------------------------------------------------------
def test_identification_and_state_rules(raw):
    assert raw.ask(b"V\r") == b"V1013\r"
    assert raw.ask(b"v\r") == b"vSTM32\r"
    assert raw.ask(b"N\r") == b"NA123\r"
    assert raw.ask(b"t1230\r") == b"\a"  # closed: no transmit
    assert raw.ask(b"F\r") == b"\a"  # status only while open
    assert raw.ask(b"O\r") == b"\a"  # no bitrate chosen yet
    assert raw.ask(b"S9\r") == b"\a"
    assert raw.ask(b"s031C\r") == b"\r"  # BTR 03/1C = 125 kbit/s at 8 MHz
    assert raw.ask(b"S6\r") == b"\r"
    assert raw.ask(b"\r") == b"\r"  # python-can's empty FD data-rate line
    assert raw.ask(b"O\r") == b"\r"
    assert raw.ask(b"O\r") == b"\a"  # already open
    assert raw.ask(b"S6\r") == b"\a"
    assert raw.ask(b"Z1\r") == b"\a"
    assert raw.ask(b"M00000000\r") == b"\a"
    assert raw.ask(b"F\r") == b"F00\r"
    assert raw.ask(b"t1230\a") == b"z\r"  # BELL accepted as a terminator
    assert raw.ask(b"C\r") == b"\r"
    assert raw.ask(b"C\r") == b"\r"


def test_malformed_transmits(raw, node):
    opened(raw)
    for bad in (b"t12\r", b"t1239\r", b"t12321\r", b"t123211\r", b"t8000\r", b"t12G0\r",
                b"T200000000\r", b"T1234\r", b"r1231AA\r", b"R1234567\r", b"t1231ZZ\r"):
        assert raw.ask(bad) == b"\a", bad
    assert node.recv(0) is None
    assert raw.ask(b"t7FF2a0b1\r") == b"z\r"  # lowercase hex is accepted
    assert raw.ask(b"T1FFFFFFF0\r") == b"Z\r"
    assert raw.ask(b"r0018\r") == b"z\r"
    assert raw.ask(b"R000000010\r") == b"Z\r"
    got = [node.recv(1.0) for _ in range(4)]
    assert [(m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data))
            for m in got] == [(0x7FF, False, False, 2, b"\xa0\xb1"),
                              (0x1FFFFFFF, True, False, 0, b""),
                              (0x001, False, True, 8, b""), (0x1, True, True, 0, b"")]


def test_garbage_then_resync(raw):
    assert raw.replies(0) == []
    raw.send(b"\x01\xffjunk!\rV\r")
    assert raw.replies(2) == [b"\a", b"V1013\r"]
    raw.send(b"X" * 200 + b"\rN\r")  # overlong: one BELL, skipped to the next CR
    assert raw.replies(2) == [b"\a", b"NA123\r"]
    raw.send(b"Q\r")
    assert raw.replies(1) == [b"\a"]


def test_timestamps(raw, node):
    assert raw.ask(b"Z2\r") == b"\a"
    assert raw.ask(b"Z1\r") == b"\r"
    opened(raw)
    node.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\xaa\xbb"))
    node.send(can.Message(arbitration_id=0x10, is_extended_id=True, is_remote_frame=True,
                          dlc=2))
    first, second = raw.replies(2)
    match = re.fullmatch(rb"t1232AABB([0-9A-F]{4})\r", first)
    assert match, first
    assert int(match.group(1), 16) < 60_000
    assert re.fullmatch(rb"R000000102[0-9A-F]{4}\r", second), second
    assert raw.ask(b"C\r") == b"\r"
    assert raw.ask(b"Z0\r") == b"\r"
    opened(raw)
    node.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\xaa\xbb"))
    assert raw.replies(1) == [b"t1232AABB\r"]


def _stamped(raw: RawPort, channel: str, count: int,
             data: bytes = b"\x01") -> list[tuple[float, int]]:
    """Send ``count`` frames one at a time from a node that stamps each with when it sent
    it, as the node twins do (sims.can_time: the adapter's stamp then follows from the send,
    not from when python-can's send got round to reading the clock); (monotonic send time,
    stamp) of each."""
    out = []
    node = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                   preserve_timestamps=True)
    try:
        for _ in range(count):
            sent_ns = time.monotonic_ns()
            node.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=data,
                                  timestamp=bus_timestamp(sent_ns)))
            (line,) = raw.replies(1)
            # the send instant as the adapter reads it back, to the last bit of the float
            out.append((bus_mono_s(bus_timestamp(sent_ns)), int(line[-5:-1], 16)))
    finally:
        node.shutdown()
    return out


def test_timestamps_are_the_adapters_ms_at_the_frames_last_bit(make_adapter, link, channel):
    adapter = make_adapter(clock_start_ms=1234.0)
    raw = RawPort(link)
    try:
        assert raw.ask(b"Z1\r") == b"\r"
        opened(raw)
        for sent, stamp in _stamped(raw, channel, 20, b"\x55" * 8):
            # stamped after the frame's wire time (0.24 ms at 500 kbit/s), before it is read
            done = sent + frame_bits(8, False, False) / 500_000
            assert adapter.adapter_ms(done) <= stamp <= adapter.adapter_ms(time.monotonic())
    finally:
        raw.close()


def test_the_adapters_crystal_drifts_and_its_counter_wraps_at_60000(make_adapter, link,
                                                                     channel):
    # 2 % fast (exaggerated, to show in a second), the first frame sent 1 s before the wrap
    # (the counter is set then, not at power-up: on a busy machine the set-up may take longer
    # than the time left before the wrap)
    adapter = make_adapter(clock_drift_ppm=20_000.0, clock_start_ms=59_500.0)
    raw = RawPort(link)
    try:
        assert raw.ask(b"Z1\r") == b"\r"
        opened(raw)
        for _ in range(5):
            adapter.clock_start_ms += 59_000 - adapter.adapter_ms(time.monotonic())
            first = _stamped(raw, channel, 1)[0]
            if first[1] >= 59_000:
                break
        else:
            pytest.fail("no frame stamped before the wrap in 5 tries")
        wait_for(lambda: adapter.adapter_ms(time.monotonic()) > 60_200, 3.0, "the wrap")
        last = _stamped(raw, channel, 1)[0]
        assert last[1] < first[1]                                   # wrapped
        ticks = last[1] + 60_000 - first[1]
        host_ms = (last[0] - first[0]) * 1000
        assert ticks == pytest.approx(host_ms * 1.02, abs=3.0)    # 2 % more ms than the host
        assert abs(ticks - host_ms) > 10
    finally:
        raw.close()


def test_an_adapter_without_timestamps_refuses_z(make_adapter, link, node):
    make_adapter(timestamps_supported=False)
    raw = RawPort(link)
    try:
        assert raw.ask(b"Z1\r") == b"\a"
        assert raw.ask(b"Z0\r") == b"\a"
        opened(raw)
        node.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\xaa"))
        assert raw.replies(1) == [b"t1231AA\r"]
    finally:
        raw.close()


def test_listen_only_refuses_transmit(raw, node, adapter):
    opened(raw, mode=b"L")
    node.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x07"))
    assert raw.replies(1) == [b"t321107\r"]
    assert raw.ask(b"t1230\r") == b"\a"
    assert raw.ask(b"T000001230\r") == b"\a"
    assert node.recv(0) is None and adapter.frames_from_client == 0


def test_frames_only_while_open(raw, node, adapter):
    node.send(can.Message(arbitration_id=0x1, is_extended_id=False))
    wait_for(lambda: adapter.frames_dropped == 1, 2.0, "frame dropped while closed")
    opened(raw)
    node.send(can.Message(arbitration_id=0x2, is_extended_id=False))
    assert raw.replies(1) == [b"t0020\r"]


def test_acceptance_filter(raw, node):
    # SJA1000 single filter: code bits 31..21 = id, mask 1 = don't care: only id 0x123 passes.
    assert raw.ask(b"M%08X\r" % (0x123 << 21)) == b"\r"
    assert raw.ask(b"m%08X\r" % (0xFFFFFFFF & ~(0x7FF << 21))) == b"\r"
    assert raw.ask(b"m1234\r") == b"\a"
    opened(raw)
    for can_id in (0x124, 0x122, 0x123):
        node.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=b"\x01"))
    assert raw.replies(1) == [b"t123101\r"]


# --- faults -----------------------------------------------------------------------------
def test_bus_off_and_recovery(raw, node, adapter):
    opened(raw)
    adapter.bus_off(None)
    assert raw.ask(b"t1230\r") == b"\a"
    assert raw.ask(b"F\r") == b"FA4\r"
    node.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b"\x01"))
    wait_for(lambda: adapter.frames_dropped == 1, 2.0, "frame dropped while bus-off")
    assert raw.ask(b"V\r") == b"V1013\r"  # nothing was forwarded before the reply
    assert node.recv(0) is None

    adapter.recover()
    assert raw.ask(b"F\r") == b"F00\r"
    assert raw.ask(b"t0551AA\r") == b"z\r"
    assert node.recv(1.0).data == b"\xaa"
    node.send(can.Message(arbitration_id=0x56, is_extended_id=False, data=b"\x02"))
    assert raw.replies(1) == [b"t056102\r"]

    adapter.bus_off(0.2)  # recovers by itself
    assert raw.ask(b"t1230\r") == b"\a"
    wait_for(lambda: not adapter.is_bus_off, 3.0, "automatic recovery")
    assert raw.ask(b"t1230\r") == b"z\r"


def test_unplug_and_replug(adapter, node, make_client, link):
    client = make_client()
    wait_for(lambda: adapter.mode == "open", 2.0, "open")
    adapter.unplug()
    assert not os.path.exists(link)
    with pytest.raises(can.CanOperationError):
        client.send(can.Message(arbitration_id=0x1, is_extended_id=False))
    with pytest.raises(can.CanInitializationError):
        make_client()
    adapter.replug()
    assert adapter.mode == "closed" and adapter.bitrate is None  # freshly powered
    second = make_client()
    wait_for(lambda: adapter.mode == "open", 2.0, "open after replug")
    node.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b"\x42"))
    got = second.recv(2.0)
    assert got is not None and got.arbitration_id == 0x42

    adapter.unplug(replug_after_s=0.1)
    wait_for(lambda: os.path.exists(link), 3.0, "automatic replug")
    third = make_client()
    third.send(can.Message(arbitration_id=0x43, is_extended_id=False, data=b"\x43"))
    got = node.recv(2.0)
    assert got is not None and got.arbitration_id == 0x43


def test_bitrate_mismatch_drops_frames(raw, node, adapter):
    opened(raw, bitrate=b"S5")  # 250 kbit/s on a 500 kbit/s bus
    assert adapter.bitrate_mismatch
    assert raw.ask(b"t1230\r") == b"z\r"  # queued by the adapter, never acknowledged on the bus
    assert adapter.transmits_dropped == 1 and node.recv(0) is None
    node.send(can.Message(arbitration_id=0x77, is_extended_id=False))
    wait_for(lambda: adapter.frames_dropped == 1, 2.0, "received frame dropped")
    assert raw.ask(b"F\r") == b"F80\r"
    assert raw.ask(b"C\r") == b"\r"
    opened(raw)
    assert raw.ask(b"F\r") == b"F00\r"
    node.send(can.Message(arbitration_id=0x78, is_extended_id=False))
    assert raw.replies(1) == [b"t0780\r"]


def test_bitrate_mismatch_python_can(adapter, node, make_client):
    client = make_client(bitrate=250_000)
    wait_for(lambda: adapter.mode == "open", 2.0, "open")
    client.send(can.Message(arbitration_id=0x1, is_extended_id=False))
    wait_for(lambda: adapter.transmits_dropped == 1, 2.0, "transmit dropped")
    assert node.recv(0) is None


def test_forwarding_is_paced_at_the_bus_rate(raw, node, adapter):
    opened(raw)
    count = 200
    start = time.monotonic()
    for i in range(count):
        node.send(can.Message(arbitration_id=0x100, is_extended_id=False,
                              data=i.to_bytes(2, "big") * 4))
    lines = raw.replies(count, timeout=5.0)
    elapsed = time.monotonic() - start
    assert lines[-1] == b"t1008" + (count - 1).to_bytes(2, "big").hex().upper().encode() * 4 \
        + b"\r"
    bus_time = count * frame_bits(8, False, False) / 500_000
    assert elapsed >= 0.95 * bus_time, (elapsed, bus_time)


# --- a CANopen master through the adapter -----------------------------------------------
def test_canopen_sdo_upload(adapter, channel, link):
    od = canopen.ObjectDictionary()
    var = canopen.objectdictionary.ODVariable("Device type", 0x1000, 0)
    var.data_type = canopen.objectdictionary.UNSIGNED32
    var.default = 0x00020196
    od.add_object(var)
    twin_net = canopen.Network()
    twin_net.connect(interface="virtual", channel=channel, receive_own_messages=False)
    master = canopen.Network()
    try:
        twin_net.create_node(5, od)
        master.connect(interface="slcan", channel=link, bitrate=500_000, sleep_after_open=0)
        node = master.add_node(5, canopen.ObjectDictionary())
        assert node.sdo.upload(0x1000, 0) == (0x00020196).to_bytes(4, "little")
    finally:
        master.disconnect()
        twin_net.disconnect()
