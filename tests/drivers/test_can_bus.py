"""BufferedSlcanBus: the batch reader gives the frames python-can's parser gives, across
partial reads, replies and garbage, over a real pseudo-terminal."""

from __future__ import annotations

import os
import time
import tty

import can
import pytest

from drivers.can.bus import BufferedSlcanBus

# what an adapter sends: frames of every kind, with and without timestamps, and replies
LINES = [
    b"t1818" + b"0102030405060708",
    b"t18220A0B",
    b"t7FF0",
    b"T1ABCDEF88" + b"1122334455667788",
    b"x00000101211FF",                # CANdapter's extended frame
    b"r1234",
    b"R000001232",
    b"t1812BEEF" + b"1A2B",           # a timestamp after the data (Z1)
    b"d123A" + b"00" * 16,            # CAN FD, DLC 10 = 16 bytes
    b"B123456789" + b"AA" * 12,       # CAN FD with bit-rate switch, DLC 9 = 12 bytes
    b"z",                             # a transmit acknowledged
    b"F00",                           # status flags
]


@pytest.fixture
def port():
    """A BufferedSlcanBus on a pty's slave; the test writes the adapter's side."""
    master, slave = os.openpty()
    tty.setraw(master)
    bus = BufferedSlcanBus(channel=os.ttyname(slave), bitrate=500_000, sleep_after_open=0)
    os.read(master, 4096)   # the set-up commands (C, S6, O)
    yield bus, master
    shut(bus)
    os.close(slave)
    os.close(master)


def shut(bus: BufferedSlcanBus) -> None:
    """Shut the bus down even if its adapter is gone (no leaked descriptor)."""
    try:
        bus.shutdown()
    except can.CanOperationError:
        bus.serialPortOrig.close()


def _python_can(bus: BufferedSlcanBus) -> list[tuple[int, bool, bytes]]:
    """The data frames python-can's own parser (recv) finds in what the port holds."""
    frames = []
    message = bus.recv(0.2)
    while message is not None:
        if not message.is_remote_frame:
            frames.append((message.arbitration_id, message.is_extended_id, bytes(message.data)))
        message = bus.recv(0.05)
    return frames


def test_batch_reader_gives_what_python_can_parses(port):
    bus, master = port
    stream = b"".join(line + b"\r" for line in LINES) + b"\a"   # and a refused command
    os.write(master, stream)
    fast = []
    deadline = time.monotonic() + 2
    while len(fast) < 8 and time.monotonic() < deadline:
        fast += bus.recv_data_frames(0.2)
    os.write(master, stream)
    assert fast == _python_can(bus)
    assert fast[0] == (0x181, False, bytes(range(1, 9)))
    assert fast[3] == (0x1ABCDEF8, True, bytes.fromhex("1122334455667788"))
    assert fast[5] == (0x181, False, b"\xbe\xef")
    assert len(fast) == 8 and bus.bad_lines == 0


def test_a_line_split_across_reads_and_the_timeout(port):
    bus, master = port
    start = time.monotonic()
    assert bus.recv_data_frames(0.05) == []                    # nothing: after the timeout
    assert time.monotonic() - start >= 0.04
    os.write(master, b"z\rt18140000")
    assert bus.recv_data_frames(0.05) == []                    # a reply and half a frame
    os.write(master, b"0010\rt1820\r")
    assert bus.recv_data_frames(0.5) == [(0x181, False, b"\x00\x00\x00\x10"), (0x182, False, b"")]


def test_garbage_is_counted_and_skipped(port):
    bus, master = port
    os.write(master, b"t18\rtXYZ8\rt1814zz\rt181A0102\r\xff\xfe\rt1812ABCD\r")
    assert bus.recv_data_frames(0.5) == [(0x181, False, b"\xab\xcd")]
    assert bus.bad_lines == 4


def test_an_unplugged_adapter_is_an_error():
    master, slave = os.openpty()
    bus = BufferedSlcanBus(channel=os.ttyname(slave), bitrate=500_000, sleep_after_open=0)
    try:
        os.close(master)                       # the adapter is gone: the port reads EIO
        with pytest.raises(can.CanOperationError):
            bus.recv_data_frames(0.5)
    finally:
        shut(bus)
        os.close(slave)


def test_the_session_reads_its_frames_through_the_batch_reader(port):
    from drivers.can.raw_frame import RawEncoderCodec, RawLayout
    from drivers.can.raw_session import RawEncoder, RawEncoderSession

    bus, master = port
    encoder = RawEncoder("left", "left_wheel", RawLayout(0x181), RawEncoderCodec("quadrature"),
                         4096, 1000)
    session = RawEncoderSession(lambda **kwargs: bus, [encoder])
    session.open()
    # ours, an extended frame with the same number (not ours: python-can's filters would
    # drop it), another id, a remote frame, ours again
    os.write(master, b"t1814E8030000\rT000001814FFFF0000\rt1824FFFF0000\rr1814\r"
                     b"t1814F0030000\r")
    readings = []
    deadline = time.monotonic() + 2
    while len(readings) < 2 and time.monotonic() < deadline:
        readings += [m.value for m in session.poll()]
    assert [(r.joint, r.raw, r.counts) for r in readings] == [("left_wheel", 1000, 1000),
                                                              ("left_wheel", 1008, 1008)]
    assert readings[0].stamp_mono_ns < readings[1].stamp_mono_ns   # one batch, rising stamps
    assert encoder.stats.frames == 2 and encoder.stats.bad_frames == 0
