"""The serial transport's read path on a real pseudo-terminal: one wake-up per threshold of
bytes, everything buffered returned by one ``read_some``."""

from __future__ import annotations

import os
import termios

import pytest

from drivers.transport.serial import SerialPort, SerialSettings


@pytest.fixture
def port(tmp_path):
    """A SerialPort on the slave of a pty (through a symlink, as the twins link theirs);
    yields (port, master fd)."""
    master, slave = os.openpty()
    link = tmp_path / "tty"
    os.symlink(os.ttyname(slave), link)
    serial_port = SerialPort(str(link), SerialSettings(115200, 8, "N", 1), read_timeout_s=0.5)
    serial_port.open()
    yield serial_port, master
    serial_port.close()
    os.close(master)
    os.close(slave)


def test_one_read_some_returns_everything_buffered_past_the_ttys_64_byte_reads(port):
    # with VMIN above 64 a tty's read() hands out 64 bytes at a time: read_some must not
    # leave the rest of a 700-byte frame in the buffer for another wake-up
    serial_port, master = port
    assert serial_port.set_wake_threshold(700)   # VMIN 255, as a SICK telegram sets it
    frame = bytes(range(256)) * 2 + bytes(188)
    os.write(master, frame)
    data, _ = serial_port.read_some()
    assert data == frame


def test_the_wake_threshold_is_set_once_per_value_vmin_can_hold(port, monkeypatch):
    serial_port, master = port
    calls = []
    real = termios.tcsetattr
    monkeypatch.setattr(termios, "tcsetattr", lambda *a: (calls.append(a[2][6]), real(*a)))
    for needed in (732, 500, 300, 255):          # all VMIN 255: one write of termios
        assert serial_port.set_wake_threshold(needed)
    assert serial_port.set_wake_threshold(7)
    assert [cc[termios.VMIN] for cc in calls] == [255, 7]
    os.write(master, b"abc")                     # under the threshold: not readable ...
    data, _ = serial_port.read_some()            # ... until the read timeout returns it
    assert data == b"abc"
