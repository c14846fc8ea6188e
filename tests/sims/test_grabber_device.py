"""The twin's capture device through the driver's socket client: V4L2 semantics end to end.

A synthetic producer writes each line's frame-row number into its pixels (top field = even
rows), so layouts can be checked exactly; no rendering is involved here.
"""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import DeviceNotFound, TransportError
from drivers.video import source as v
from drivers.video.simv4l2 import SCHEME, SimV4l2Source
from drivers.video.source import FormatRequest
from drivers.video.standards import BT601, PAL
from sims.video.v4l2_server import GrabberDevice, GrabberServer
from tests.conftest import wait_for
from tests.video_helpers import RowNumbers


@pytest.fixture
def twin(tmp_path):
    producer = RowNumbers()
    device = GrabberDevice(producer, BT601, PAL)
    server = GrabberServer(str(tmp_path / "video0"), device)
    server.start()
    yield server, producer
    server.close()


def open_source(server: GrabberServer) -> SimV4l2Source:
    src = SimV4l2Source(SCHEME + server.path)
    src.open()
    return src


def test_negotiation_adjusts_like_a_decoder(twin):
    server, _ = twin
    src = open_source(server)
    try:
        any_full = src.set_format(FormatRequest(640, 480, "GREY", v.FIELD_ANY))
        assert (any_full.width, any_full.height, any_full.field) == (720, 576, v.FIELD_INTERLACED)
        assert any_full.bytesperline == 720 and any_full.sizeimage == 720 * 576
        any_half = src.set_format(FormatRequest(720, 240, "YUYV", v.FIELD_ANY))
        assert (any_half.height, any_half.field, any_half.bytesperline) == (288, v.FIELD_BOTTOM,
                                                                          1440)
        progressive = src.set_format(FormatRequest(720, 576, "GREY", v.FIELD_NONE))
        assert progressive.field == v.FIELD_INTERLACED
        odd = src.set_format(FormatRequest(720, 576, "RGB3", v.FIELD_SEQ_TB))
        assert (odd.fourcc, odd.field) == ("YUYV", v.FIELD_SEQ_TB)
        crop = src.crop_capability()
        assert (crop.pixelaspect.numerator, crop.pixelaspect.denominator) == (54, 59)
        assert crop.bounds.width == 720
        assert src.query_standard() == v.STD_PAL
        src.set_input(1)
        assert src.query_standard() == 0     # nothing on the S-Video input
    finally:
        src.close()


def test_interlaced_stream_sequence_stamps_and_layout(twin):
    server, producer = twin
    src = open_source(server)
    try:
        fmt = src.set_format(FormatRequest(720, 576, "GREY", v.FIELD_INTERLACED))
        assert src.start(4) == 4
        got = []
        for _ in range(5):
            buf = src.dequeue(1.0)
            assert buf is not None
            frame = np.frombuffer(buf.data, np.uint8).reshape(576, fmt.bytesperline)
            got.append((buf.sequence, buf.timestamp_ns, buf.flags, buf.field, frame[:, 0].copy()))
            src.requeue(buf)
    finally:
        src.close()
    sequences = [g[0] for g in got]
    assert sequences == list(range(sequences[0], sequences[0] + 5))
    stamps = np.diff([g[1] for g in got])
    assert np.all(np.abs(stamps - 40_000_000) < 1_000)          # the frame clock, exactly
    for seq, _, flags, field, column in got:
        assert flags & v.BUF_FLAG_TIMESTAMP_MASK == v.BUF_FLAG_TIMESTAMP_MONOTONIC
        assert flags & v.BUF_FLAG_TSTAMP_SRC_MASK == v.BUF_FLAG_TSTAMP_SRC_EOF
        assert field == v.FIELD_INTERLACED
        frame_index = seq   # no drops: frame n carried sequence n
        assert np.array_equal(column, (np.arange(576) + 3 * frame_index) % 256)
    # the second field is exposed a field later than the first
    t_first, t_second = producer.instants[0]
    assert t_second - t_first == pytest.approx(0.020, abs=1e-6)


def test_slow_consumer_gets_gaps_in_the_sequence(twin):
    server, _ = twin
    src = open_source(server)
    try:
        src.set_format(FormatRequest(720, 576, "GREY", v.FIELD_INTERLACED))
        src.start(2)
        held = [src.dequeue(1.0), src.dequeue(1.0)]       # keep both buffers
        assert all(b is not None for b in held)
        wait_for(lambda: server.device.counters.dropped >= 3, 2.0, "dropped frames")
        last = held[1].sequence
        for buf in held:
            src.requeue(buf)
        nxt = src.dequeue(1.0)
        assert nxt is not None and nxt.sequence - last - 1 >= 3
        src.requeue(nxt)
    finally:
        src.close()


def test_alternate_fields_share_the_sequence(twin):
    server, _ = twin
    src = open_source(server)
    try:
        fmt = src.set_format(FormatRequest(720, 576, "GREY", v.FIELD_ALTERNATE))
        assert fmt.height == 288
        src.start(6)
        bufs = []
        for _ in range(4):
            buf = src.dequeue(1.0)
            assert buf is not None
            rows = np.frombuffer(buf.data, np.uint8).reshape(288, 720)[:, 0].copy()
            bufs.append((buf.sequence, buf.field, buf.timestamp_ns, rows))
            src.requeue(buf)
    finally:
        src.close()
    if bufs[0][1] == v.FIELD_BOTTOM:      # started mid-frame
        bufs = bufs[1:]
    top, bottom = bufs[0], bufs[1]
    assert (top[1], bottom[1]) == (v.FIELD_TOP, v.FIELD_BOTTOM)
    assert top[0] == bottom[0]
    assert bottom[2] - top[2] == pytest.approx(20_000_000, abs=1_000)
    assert np.array_equal(top[3] % 2, np.full(288, (3 * top[0]) % 2))   # even rows only


def test_no_signal_then_relock_flags_the_first_frame(twin):
    server, _ = twin
    src = open_source(server)
    try:
        src.set_format(FormatRequest(720, 576, "GREY", v.FIELD_INTERLACED))
        src.start(4)
        first = src.dequeue(1.0)
        assert first is not None and not first.flags & v.BUF_FLAG_ERROR
        src.requeue(first)
        server.call_soon(lambda: server.device.lose_signal(0.2))
        wait_for(lambda: server.device.counters.no_signal >= 5, 2.0, "frames without signal")
        flagged = None
        for _ in range(10):
            buf = src.dequeue(1.0)
            assert buf is not None
            if buf.flags & v.BUF_FLAG_ERROR:
                flagged = buf.sequence
            src.requeue(buf)
            if flagged is not None:
                break
        assert flagged is not None
    finally:
        src.close()


def test_second_client_may_open_but_not_take_the_queue_and_unplug_is_enodev(twin):
    server, _ = twin
    src = open_source(server)
    src.set_format(FormatRequest(720, 576, "GREY", v.FIELD_INTERLACED))
    src.start(2)
    other = open_source(server)
    try:
        assert other.query_standard() == v.STD_PAL          # a second open is allowed
        with pytest.raises(TransportError, match="EBUSY"):
            other.start(2)
        with pytest.raises(TransportError, match="EBUSY"):
            other.set_format(FormatRequest(720, 576, "YUYV", v.FIELD_INTERLACED))
    finally:
        other.close()
    server.unplug()
    wait_for(lambda: server._listener is None, 2.0, "the node to go")
    try:
        with pytest.raises(TransportError):
            src.query_standard()
    finally:
        src.close()
    with pytest.raises(DeviceNotFound):
        SimV4l2Source(SCHEME + server.path).open()
    server.replug()
    wait_for(lambda: server._listener is not None, 2.0, "the node to return")
    again = open_source(server)
    again.close()
