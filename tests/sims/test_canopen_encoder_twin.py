"""CiA 406 encoder twin against an in-process canopen master and a raw frame recorder."""

from __future__ import annotations

import struct
import threading
import time
import uuid

import can
import canopen
import pytest
from canopen.sdo import SdoAbortedError

from sims.can_time import bus_mono_s
from sims.canopen_encoder_twin import EDS_PATH, CanopenEncoderTwin
from tests.conftest import wait_for

NODE = 5
TPDO1, TPDO2, HEARTBEAT, SDO_TX, SDO_RX = 0x185, 0x285, 0x705, 0x585, 0x605
RANGE = 0x2000000


class Shaft:
    """Shaft angle in revolutions: ``revs`` plus ``rate`` rev/s since construction."""

    def __init__(self, revs: float = 0.0, rate: float = 0.0) -> None:
        self.revs = revs
        self.rate = rate
        self.t0 = time.monotonic_ns()

    def __call__(self, mono_ns: int) -> float:
        return self.revs + self.rate * (mono_ns - self.t0) / 1e9


class Recorder(can.Listener):
    """Every frame on the channel, with when it was sent [monotonic s]: the node twin stamps
    its frames with that (sims.can_time); python-can stamps the test's own when they are
    sent. Not when the recorder's notifier got round to them, on a busy machine later."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.lock = threading.Lock()
        self.log: list[tuple[float, int, bytes]] = []
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg: can.Message) -> None:
        with self.lock:
            self.log.append((bus_mono_s(msg.timestamp), msg.arbitration_id, bytes(msg.data)))

    def mark(self) -> int:
        with self.lock:
            return len(self.log)

    def frames(self, cob_id: int, since: int = 0) -> list[tuple[float, bytes]]:
        with self.lock:
            return [(t, d) for t, i, d in self.log[since:] if i == cob_id]

    def data(self, cob_id: int, since: int = 0) -> list[bytes]:
        return [d for _, d in self.frames(cob_id, since)]

    def send(self, cob_id: int, data: bytes) -> int:
        mark = self.mark()
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        return mark

    def sdo(self, request: bytes, timeout: float = 2.0) -> bytes:
        """Send a raw SDO request for node 5; the response's 8 bytes."""
        mark = self.send(SDO_RX, request)
        return wait_for(lambda: self.data(SDO_TX, mark) and self.data(SDO_TX, mark)[0],
                        timeout, f"SDO response to {request.hex(' ')}")

    def barrier(self) -> None:
        """Round-trip an SDO upload: every frame the twin sent before it is now logged."""
        self.sdo(bytes.fromhex("40 01 10 00 00 00 00 00"))

    def wait_count(self, cob_id: int, count: int, since: int, timeout: float = 3.0) -> list:
        return wait_for(lambda: len(self.frames(cob_id, since)) >= count
                        and self.frames(cob_id, since), timeout,
                        f"{count} frames on {cob_id:03X}")

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


class Rig:
    def __init__(self, shaft: Shaft) -> None:
        self.channel = f"cia406-{uuid.uuid4().hex}"
        self.shaft = shaft
        self.rec = Recorder(self.channel)
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.05
        self.net.connect(interface="virtual", channel=self.channel)
        self.node = self.net.add_node(NODE, EDS_PATH)
        self.twin = CanopenEncoderTwin(self.channel, NODE, shaft)

    def nmt(self, command: int, node: int = NODE) -> int:
        return self.rec.send(0x000, bytes([command, node]))

    def start(self, period_ms: int = 20, heartbeat_ms: int = 0) -> int:
        """Configure TPDO1's period (and 1017), start the node; the mark before the start."""
        self.node.sdo[0x1800][5].raw = period_ms
        if heartbeat_ms:
            self.node.sdo[0x1017].raw = heartbeat_ms
        mark = self.nmt(0x01)
        self.rec.barrier()
        return mark

    def heartbeats(self, state: int, count: int, since: int, timeout: float = 3.0) -> int:
        """Wait for ``count`` heartbeats carrying ``state``; the mark after the last."""
        wait_for(lambda: self.rec.data(HEARTBEAT, since).count(bytes([state])) >= count,
                 timeout, f"{count} heartbeats {state:02X}")
        return self.rec.mark()

    def wait_bootup(self, since: int) -> int:
        """Wait for a boot-up frame; the mark after it (the twin's earlier frames are in)."""
        wait_for(lambda: b"\x00" in self.rec.data(HEARTBEAT, since), 3.0, "boot-up")
        return self.rec.mark()

    def close(self) -> None:
        self.twin.close()
        self.net.disconnect()
        self.rec.close()


@pytest.fixture
def rig():
    made: list[Rig] = []

    def make(shaft: Shaft | None = None, start: bool = True) -> Rig:
        r = Rig(shaft or Shaft())
        made.append(r)
        if start:
            r.twin.start()
            r.rec.wait_count(HEARTBEAT, 1, 0)
        return r

    yield make
    for r in made:
        r.close()


def position_of(payload: bytes) -> int:
    return struct.unpack_from("<I", payload)[0]


def test_eds_loads_as_local_and_remote_node():
    od = canopen.import_od(EDS_PATH, NODE)
    assert od[0x1000].default == 0x00020196
    assert od[0x1800][1].default == 0x185 and od[0x1801][1].default == 0x285
    assert od[0x1800][2].default == 254 and od[0x1801][2].default == 1
    assert od[0x1A00][1].default == 0x60040020 and od[0x1A00][2].default == 0x60300110
    assert od[0x6001].default == 8192 and od[0x6002].default == RANGE
    assert od[0x6004].pdo_mappable and not od[0x6004].writable
    assert od[0x6030][1].pdo_mappable and od[0x6501].default == 8192
    assert od[0x6502].default == 4096
    for net, node in ((canopen.Network(), canopen.LocalNode(NODE, od)),
                      (canopen.Network(), canopen.RemoteNode(NODE, EDS_PATH))):
        net[NODE] = node  # an unconnected network: reading maps from the OD needs one
        node.tpdo.read(from_od=True)
        assert [(v.index, v.subindex, v.length) for v in node.tpdo[1].map] == [
            (0x6004, 0, 32), (0x6030, 1, 16)]
        assert node.tpdo[1].cob_id == 0x185 and node.tpdo[2].cob_id == 0x285
        assert [(v.index, v.subindex, v.length) for v in node.tpdo[2].map] == [(0x6004, 0, 32)]


def test_power_on_boot_up_then_pre_operational(rig):
    r = rig(start=False)
    r.twin.start()
    r.rec.wait_count(HEARTBEAT, 1, 0)
    assert r.rec.data(HEARTBEAT) == [b"\x00"]
    assert r.twin.state == "PRE-OPERATIONAL"
    assert r.rec.sdo(bytes.fromhex("40 17 10 00 00 00 00 00")) == bytes.fromhex(
        "4B 17 10 00 00 00 00 00")  # 1017 = 0: no heartbeat until the master sets one
    assert r.rec.data(HEARTBEAT) == [b"\x00"]
    r.node.sdo[0x1017].raw = 20
    r.heartbeats(0x7F, 2, 0)


def test_sdo_golden_frames(rig):
    r = rig(Shaft((0xABC123 + 0.5) / 8192))
    sdo = r.rec.sdo
    assert sdo(bytes.fromhex("40 04 60 00 00 00 00 00")) == bytes.fromhex(
        "43 04 60 00 23 C1 AB 00")
    assert sdo(bytes.fromhex("40 00 60 00 00 00 00 00")) == bytes.fromhex(
        "4B 00 60 00 04 00 00 00")
    assert sdo(bytes.fromhex("40 01 10 00 00 00 00 00")) == bytes.fromhex(
        "4F 01 10 00 00 00 00 00")
    assert sdo(bytes.fromhex("40 00 10 00 00 00 00 00")) == bytes.fromhex(
        "43 00 10 00 96 01 02 00")
    assert sdo(bytes.fromhex("23 03 60 00 E8 03 00 00")) == bytes.fromhex(
        "60 03 60 00 00 00 00 00")
    assert sdo(bytes.fromhex("40 04 60 00 00 00 00 00")) == bytes.fromhex(
        "43 04 60 00 E8 03 00 00")
    assert sdo(bytes.fromhex("2B 17 10 00 64 00 00 00")) == bytes.fromhex(
        "60 17 10 00 00 00 00 00")
    assert sdo(bytes.fromhex("23 04 60 00 01 00 00 00")) == bytes.fromhex(
        "80 04 60 00 02 00 01 06")
    assert sdo(bytes.fromhex("40 10 60 00 00 00 00 00")) == bytes.fromhex(
        "80 10 60 00 00 00 02 06")
    assert sdo(bytes.fromhex("40 30 60 05 00 00 00 00")) == bytes.fromhex(
        "80 30 60 05 11 00 09 06")
    # The twin's own value checks: 6001 = 0, 6001 > 6501, 6003 >= range, RTR-only type.
    assert sdo(bytes.fromhex("23 01 60 00 00 00 00 00")) == bytes.fromhex(
        "80 01 60 00 30 00 09 06")
    assert sdo(bytes.fromhex("23 01 60 00 01 20 00 00")) == bytes.fromhex(
        "80 01 60 00 30 00 09 06")
    assert sdo(bytes.fromhex("23 03 60 00 00 00 00 02")) == bytes.fromhex(
        "80 03 60 00 30 00 09 06")
    assert sdo(bytes.fromhex("2F 00 18 02 FC 00 00 00")) == bytes.fromhex(
        "80 00 18 02 30 00 09 06")
    assert sdo(bytes.fromhex("23 00 1A 01 20 00 00 10")) == bytes.fromhex(
        "80 00 1A 01 41 00 04 06")  # 1000 is not mappable
    # Rejected writes left the values alone.
    assert r.node.sdo[0x6001].raw == 8192 and r.node.sdo[0x6004].raw == 1000


def test_nmt_heartbeat_and_emcy_golden_frames(rig):
    r = rig()
    r.node.sdo[0x1017].raw = 20
    mark = r.heartbeats(0x7F, 1, 0)
    r.node.nmt.state = "OPERATIONAL"
    assert r.rec.wait_count(0x000, 1, mark)[0][1] == b"\x01\x05"
    r.heartbeats(0x05, 2, mark)
    assert r.twin.state == "OPERATIONAL"
    mark = r.rec.mark()
    assert r.twin.emergency(code=0x7300, register=0x01)
    assert r.rec.wait_count(0x085, 1, mark)[0][1] == bytes.fromhex("00 73 01 00 00 00 00 00")
    assert r.node.sdo[0x1001].raw == 0x01


def test_master_start_up_and_cyclic_tpdo1(rig):
    r = rig(Shaft(3.25))
    mark = r.rec.mark()
    r.node.nmt.send_command(0x82)  # reset communication
    r.rec.wait_count(HEARTBEAT, 1, mark)
    assert r.rec.data(HEARTBEAT, mark) == [b"\x00"]
    r.node.sdo[0x6001].raw = 4096
    r.node.sdo[0x6002].raw = 4096 * 16
    r.node.sdo[0x6000].raw = 0x0004
    r.node.sdo[0x1800][5].raw = 50
    assert r.node.sdo[0x6200].raw == 50
    mark = r.rec.mark()
    r.node.nmt.state = "OPERATIONAL"
    frames = r.rec.wait_count(TPDO1, 11, mark, timeout=3.0)
    start = r.rec.frames(0x000, mark)[0][0]
    assert 0.03 < frames[0][0] - start < 0.1  # one period after the start
    span = frames[10][0] - frames[0][0]
    assert 0.45 < span < 0.7, span  # 10 periods of 50 ms
    assert frames[0][1] == struct.pack("<Ih", 13312, 0)  # 3.25 rev x 4096, shaft at rest


def test_preset_sets_the_position_and_the_offset(rig):
    shaft = Shaft(2.0)
    r = rig(shaft)
    r.node.sdo[0x6003].raw = 1000
    assert r.node.sdo[0x6004].raw == 1000
    assert r.node.sdo[0x6509].raw == 1000 - 2 * 8192
    assert r.node.sdo[0x6003].raw == 1000
    mark = r.start()
    assert position_of(r.rec.wait_count(TPDO1, 1, mark)[0][1]) == 1000
    mark = r.rec.mark()
    shaft.revs = 2.5
    wait_for(lambda: [d for d in r.rec.data(TPDO1, mark) if position_of(d) == 1000 + 4096],
             3.0, "a TPDO1 with the new position")
    shaft.revs = 1.0  # below the preset point: wraps under zero to the top of the range
    assert r.node.sdo[0x6004].raw == RANGE + 1000 - 8192


def test_direction_bit_reverses_counting(rig):
    shaft = Shaft(0.25)
    r = rig(shaft)
    assert r.node.sdo[0x6004].raw == 2048
    r.node.sdo[0x6000].raw = 0x0005  # counter-clockwise increasing
    assert r.node.sdo[0x6500].raw == 0x0005
    assert r.node.sdo[0x6004].raw == RANGE - 2048
    shaft.revs = -0.5
    assert r.node.sdo[0x6004].raw == 4096
    shaft.revs = 0.0
    shaft.rate = 0.5
    speed = r.node.sdo[0x6030][1].raw
    assert -4096 - 2 <= speed <= -4096 + 2


def test_wrap_at_total_range_and_scaling_bit(rig):
    shaft = Shaft(12.3456)
    r = rig(shaft)
    r.node.sdo[0x6001].raw = 1000
    r.node.sdo[0x6002].raw = 10000
    assert r.node.sdo[0x6004].raw == 2345  # floor(12345.6) mod 10000
    shaft.revs = 9.9999
    assert r.node.sdo[0x6004].raw == 9999
    shaft.revs = 10.0001
    assert r.node.sdo[0x6004].raw == 0
    r.node.sdo[0x6000].raw = 0x0000  # scaling off: 6001/6002 ignored, 8192 x 4096 physical
    assert r.node.sdo[0x6500].raw == 0
    shaft.revs = 4097.5  # 1.5 rev past the full physical range
    assert r.node.sdo[0x6004].raw == 12288


def test_speed_saturates_int16(rig):
    shaft = Shaft(0.0, rate=0.5)
    r = rig(shaft)
    speed = r.node.sdo[0x6030][1].raw
    assert 4096 - 2 <= speed <= 4096 + 2
    mark = r.start()
    payload = r.rec.wait_count(TPDO1, 1, mark)[0][1]
    assert 4096 - 2 <= struct.unpack_from("<h", payload, 4)[0] <= 4096 + 2
    shaft.rate = 10.0
    assert r.node.sdo[0x6030][1].raw == 32767
    shaft.rate = -10.0
    assert r.node.sdo[0x6030][1].raw == -32768


def test_cyclic_timer_6200_mirrors_1800_5_and_restarts(rig):
    r = rig()
    r.node.sdo[0x6200].raw = 30
    assert r.node.sdo[0x1800][5].raw == 30
    mark = r.start(period_ms=30)
    frames = r.rec.wait_count(TPDO1, 6, mark)
    assert 0.12 < frames[5][0] - frames[0][0] < 0.25
    r.node.sdo[0x6200].raw = 80
    assert r.node.sdo[0x1800][5].raw == 80
    mark = r.rec.mark()
    frames = r.rec.wait_count(TPDO1, 3, mark)
    assert 0.14 < frames[2][0] - frames[0][0] < 0.3
    r.node.sdo[0x6200].raw = 0  # event timer 0: no cyclic TPDO1
    mark = r.rec.mark()
    r.node.sdo[0x1017].raw = 20
    r.heartbeats(0x05, 8, mark)
    assert len(r.rec.frames(TPDO1, mark)) <= 1  # at most one already due before the write


def test_sync_driven_tpdo2(rig):
    r = rig(Shaft(0.5))
    mark = r.start(period_ms=0)
    for k in range(1, 5):
        r.rec.send(0x080, b"")
        r.rec.wait_count(TPDO2, k, mark)
    r.rec.barrier()
    assert r.rec.data(TPDO2, mark) == [struct.pack("<I", 4096)] * 4
    r.node.sdo[0x1801][2].raw = 3
    mark = r.rec.mark()
    for _ in range(7):
        r.rec.send(0x080, b"")
    r.rec.barrier()
    assert len(r.rec.frames(TPDO2, mark)) == 2
    assert r.rec.frames(TPDO1, mark) == []


def test_pdos_stop_in_pre_operational_and_stopped(rig):
    r = rig()
    mark = r.start(period_ms=20, heartbeat_ms=30)
    r.rec.wait_count(TPDO1, 2, mark)
    r.nmt(0x80)
    r.rec.barrier()
    mark = r.rec.mark()
    r.rec.send(0x080, b"")
    r.heartbeats(0x7F, 3, mark)
    assert r.rec.frames(TPDO1, mark) == [] and r.rec.frames(TPDO2, mark) == []
    r.nmt(0x01)
    mark = r.rec.mark()
    r.rec.wait_count(TPDO1, 2, mark)
    r.nmt(0x02)
    stopped = r.heartbeats(0x04, 1, mark)
    r.rec.send(SDO_RX, bytes.fromhex("40 04 60 00 00 00 00 00"))
    r.rec.send(0x080, b"")
    r.heartbeats(0x04, 3, stopped)
    assert r.rec.frames(TPDO1, stopped) == [] and r.rec.frames(TPDO2, stopped) == []
    assert r.rec.frames(SDO_TX, stopped) == []  # no SDO in STOPPED
    assert r.twin.emergency() is False
    mark = r.nmt(0x01, node=0)  # node 0 = all
    r.rec.wait_count(TPDO1, 2, mark)


def test_reset_node_and_reset_communication(rig):
    r = rig(Shaft(1.0))
    r.node.sdo[0x6001].raw = 1000
    r.node.sdo[0x6003].raw = 7
    r.node.sdo[0x1017].raw = 40
    r.node.sdo[0x6200].raw = 30
    mark = r.nmt(0x82)  # reset communication: 1000-1FFF only
    r.wait_bootup(mark)
    assert r.node.sdo[0x1017].raw == 0
    assert r.node.sdo[0x1800][5].raw == 100 and r.node.sdo[0x6200].raw == 100
    assert r.node.sdo[0x6001].raw == 1000 and r.node.sdo[0x6004].raw == 7
    r.start(period_ms=20)
    mark = r.nmt(0x81)  # reset node: everything
    r.wait_bootup(mark)
    assert r.twin.state == "PRE-OPERATIONAL"
    assert r.node.sdo[0x6001].raw == 8192 and r.node.sdo[0x6003].raw == 0
    assert r.node.sdo[0x6509].raw == 0 and r.node.sdo[0x6004].raw == 8192
    assert r.twin.bootups == 3


def test_self_reset_stops_pdos_until_started_again(rig):
    r = rig()
    mark = r.start(period_ms=20, heartbeat_ms=20)
    r.rec.wait_count(TPDO1, 2, mark)
    mark = r.rec.mark()
    r.twin.reset()
    boot = r.wait_bootup(mark)
    r.node.sdo[0x1017].raw = 20  # back to 0 by the reset
    after = r.heartbeats(0x7F, 8, boot)
    assert r.rec.frames(TPDO1, boot) == []
    r.nmt(0x01)
    r.rec.wait_count(TPDO1, 2, after)


def test_heartbeat_loss_silences_the_node(rig):
    r = rig()
    mark = r.start(period_ms=20, heartbeat_ms=20)
    r.heartbeats(0x05, 2, mark)
    mark = r.rec.mark()
    t0 = time.monotonic()
    r.twin.heartbeat_loss(0.3)
    silent = r.rec.mark()
    r.rec.send(SDO_RX, bytes.fromhex("40 04 60 00 00 00 00 00"))
    back = wait_for(lambda: [t for t, _ in r.rec.frames(HEARTBEAT, silent) if t > t0 + 0.005],
                    3.0, "heartbeat after the silence")[0]
    assert back - t0 >= 0.29
    during = [t for t, _ in r.rec.frames(TPDO1, mark) + r.rec.frames(HEARTBEAT, mark)
              if t0 + 0.005 < t < back - 0.001]
    assert during == []
    assert r.rec.frames(SDO_TX, silent) == []  # the request sent while silent is lost
    assert r.rec.data(HEARTBEAT, silent)[-1] == b"\x05"  # carries on in OPERATIONAL
    r.rec.wait_count(TPDO1, 2, silent)
    r.rec.barrier()


def test_drop_rate_one_drops_tpdos_not_heartbeats(rig):
    r = rig()
    r.twin.drop_rate = 1.0
    mark = r.start(period_ms=20, heartbeat_ms=20)
    r.heartbeats(0x05, 8, mark)
    assert r.rec.frames(TPDO1, mark) == []
    assert r.twin.tpdos_dropped >= 4
    r.twin.drop_rate = 0.0
    r.rec.wait_count(TPDO1, 2, r.rec.mark())


def test_sdo_value_checks_through_the_master(rig):
    r = rig()
    with pytest.raises(SdoAbortedError) as err:
        r.node.sdo[0x6002].raw = RANGE + 1
    assert err.value.code == 0x06090030
    r.node.sdo[0x1A00][0].raw = 0
    for sub in range(1, 4):
        r.node.sdo[0x1A00][sub].raw = 0x60040020
    r.node.sdo[0x1A00][0].raw = 2  # 64 bits: fits
    with pytest.raises(SdoAbortedError) as err:
        r.node.sdo[0x1A00][0].raw = 3  # 96 bits
    assert err.value.code == 0x06040042
    assert r.node.sdo[0x1A00][0].raw == 2
    mark = r.start(period_ms=20)
    assert r.rec.wait_count(TPDO1, 1, mark)[0][1] == struct.pack("<II", 0, 0)
