"""The frame-grabber session against the twin's device (exact synthetic line contents):
negotiation, layouts, deinterlacing, stamps, gaps, intrinsics, failures."""

from __future__ import annotations

import threading
from fractions import Fraction

import numpy as np
import pytest

from drivers.errors import DeviceTimeout
from drivers.video import convert
from drivers.video.session import FramegrabberSession, GrabberSettings, VideoFrame
from drivers.video.simv4l2 import SCHEME, SimV4l2Source
from drivers.video.source import FormatRefused, NoSignal
from drivers.video.standards import BT601, PAL, SQUARE
from sims.video.v4l2_server import GrabberDevice, GrabberServer
from tests.conftest import wait_for
from tests.video_helpers import RowNumbers

EXPOSURE_S = 0.012


@pytest.fixture
def device(tmp_path):
    servers: list[GrabberServer] = []

    def make(scheme=BT601) -> tuple[GrabberServer, RowNumbers]:
        producer = RowNumbers()
        server = GrabberServer(str(tmp_path / f"video{len(servers)}"),
                               GrabberDevice(producer, scheme, PAL, exposure_s=EXPOSURE_S))
        server.start()
        servers.append(server)
        return server, producer

    yield make
    for server in servers:
        server.close()


def session_for(server: GrabberServer, **settings) -> FramegrabberSession:
    settings.setdefault("exposure_s", EXPOSURE_S)
    s = GrabberSettings(**settings)
    return FramegrabberSession(lambda: SimV4l2Source(SCHEME + server.path), s, "cam",
                               threading.Event())


def collect(session: FramegrabberSession, count: int) -> list[VideoFrame]:
    frames: list[VideoFrame] = []
    for _ in range(4 * count + 10):
        frames.extend(m.value for m in session.poll())
        if len(frames) >= count:
            return frames
    pytest.fail(f"only {len(frames)} frames")


def expected_rows(frame_index: int, rows: np.ndarray) -> np.ndarray:
    return convert.studio_to_full(((rows + 3 * frame_index) % 256).astype(np.uint8))


def test_weave_gives_whole_frames_stamped_at_the_older_field(device):
    server, producer = device()
    session = session_for(server, square_pixels="none")
    session.open()
    try:
        frames = collect(session, 3)
    finally:
        session.close()
    for frame in frames:
        assert frame.image.shape == (576, 720) and frame.field == "frame"
        assert np.array_equal(frame.image[:, 5], expected_rows(frame.sequence, np.arange(576)))
        # start of exposure of the top (older) field = its mid-exposure instant - exposure/2
        t_first, _ = producer.instants[frame.sequence]
        assert frame.stamp_mono_ns == pytest.approx(t_first * 1e9 - EXPOSURE_S / 2 * 1e9,
                                                    abs=2_000)
        assert frame.eof_mono_ns - frame.stamp_mono_ns == pytest.approx(
            (0.040 + EXPOSURE_S) * 1e9, abs=2_000)
    assert [f.gap for f in frames] == [0, 0, 0]


@pytest.mark.parametrize("field", ["interlaced", "interlaced_tb", "seq_tb", "alternate"])
def test_fields_come_out_in_time_order_with_their_own_stamps(device, field):
    server, producer = device()
    session = session_for(server, square_pixels="none", field=field, deinterlace="fields")
    session.open()
    try:
        frames = collect(session, 6)
    finally:
        session.close()
    if frames[0].field == "bottom":      # ALTERNATE may start at a frame's second field
        frames = frames[1:]
    for top, bottom in zip(frames[0::2], frames[1::2], strict=False):
        assert (top.field, bottom.field) == ("top", "bottom")
        assert top.sequence == bottom.sequence
        assert top.image.shape == (288, 720)
        rows = np.arange(576)
        assert np.array_equal(top.image[:, 0], expected_rows(top.sequence, rows[0::2]))
        assert np.array_equal(bottom.image[:, 0], expected_rows(top.sequence, rows[1::2]))
        t_first, t_second = producer.instants[top.sequence]
        assert top.stamp_mono_ns == pytest.approx((t_first - EXPOSURE_S / 2) * 1e9, abs=2_000)
        assert bottom.stamp_mono_ns == pytest.approx((t_second - EXPOSURE_S / 2) * 1e9,
                                                     abs=2_000)
        # a field is 288 lines of a 576-line frame: half the focal length in rows
        assert bottom.intrinsics.fy == pytest.approx(top.intrinsics.fy)
        assert top.intrinsics.cy - bottom.intrinsics.cy == pytest.approx(0.5)


def test_alternate_weave_pairs_fields_of_one_frame(device):
    server, _ = device()
    session = session_for(server, square_pixels="none", field="alternate")
    session.open()
    try:
        frames = collect(session, 3)
    finally:
        session.close()
    for frame in frames:
        assert frame.image.shape == (576, 720)
        assert np.array_equal(frame.image[:, 3], expected_rows(frame.sequence, np.arange(576)))


def test_bob_doubles_each_field_to_frame_height(device):
    server, _ = device()
    session = session_for(server, square_pixels="none", deinterlace="bob")
    session.open()
    try:
        frames = collect(session, 4)
    finally:
        session.close()
    assert {f.image.shape for f in frames} == {(576, 720)}
    assert [f.field for f in frames[:2]] == ["top", "bottom"]


def test_dropped_frames_show_as_gaps(device):
    server, _ = device()
    session = session_for(server, square_pixels="none", buffers=2)
    session.open()
    try:
        collect(session, 1)
        wait_for(lambda: server.device.counters.dropped >= 1, 2.0, "a drop")
        # the session is the slow consumer: it only dequeues when polled
        wait_for(lambda: server.device.counters.dropped >= 4, 2.0, "drops")
        frames = collect(session, 4)
    finally:
        session.close()
    assert sum(f.gap for f in frames) >= 2
    assert session.status.dropped == sum(f.gap for f in frames)
    assert session.stats("cam").extra["dropped_frames"] == session.status.dropped


def test_intrinsics_follow_the_pixel_geometry(device):
    server, _ = device()
    raw = session_for(server, square_pixels="none", focal_length_mm=6.0,
                      sensor_height_mm=4.8)
    raw.open()
    try:
        native = collect(raw, 1)[0]
    finally:
        raw.close()
    fy = 6.0 * 576 / 4.8
    assert native.intrinsics.fy == pytest.approx(fy)
    assert native.intrinsics.fx == pytest.approx(fy * 54 / 59)      # BT.601: fx < fy
    assert native.intrinsics.cx == pytest.approx(360.0)             # the 52 us window's centre
    assert native.pixel_aspect == Fraction(54, 59)
    square = session_for(server, square_pixels="crop702")
    square.open()
    try:
        resampled = collect(square, 1)[0]
    finally:
        square.close()
    assert resampled.image.shape == (576, 768)
    assert resampled.intrinsics.fx == pytest.approx(resampled.intrinsics.fy)
    assert resampled.intrinsics.cx == pytest.approx(383.5)
    assert resampled.pixel_aspect == 1


def test_square_sampling_device_needs_no_resampling(device):
    server, _ = device(SQUARE)
    session = session_for(server, width=768, square_pixels="none")
    session.open()
    try:
        frame = collect(session, 1)[0]
    finally:
        session.close()
    assert frame.image.shape == (576, 768) and frame.pixel_aspect == 1
    assert frame.intrinsics.fx == pytest.approx(frame.intrinsics.fy)


def test_refusals_name_the_problem(device):
    server, _ = device()
    wrong_standard = session_for(server, standard="ntsc")
    with pytest.raises(FormatRefused, match="the signal is standard 0xff"):
        wrong_standard.open()
    wrong_standard.close()
    no_camera = session_for(server, input_index=1)
    with pytest.raises(NoSignal, match="S-Video0"):
        no_camera.open()
    no_camera.close()
    one_field = session_for(server, field="top", deinterlace="weave")
    with pytest.raises(FormatRefused, match="weave needs both"):
        one_field.open()
    one_field.close()
    bottom_first = session_for(server, field="seq_bt")
    with pytest.raises(FormatRefused, match="field mode seq_bt refused .* offers seq_tb"):
        bottom_first.open()
    bottom_first.close()
    no_input = session_for(server, input_index=5)
    with pytest.raises(FormatRefused, match="no input 5"):
        no_input.open()
    no_input.close()


def test_loss_of_signal_times_out_then_the_error_flag_marks_relock(device):
    server, _ = device()
    session = session_for(server, square_pixels="none", frame_timeout_s=0.05)
    session.open()
    try:
        collect(session, 1)
        server.call_soon(lambda: server.device.lose_signal(0.5))
        with pytest.raises(DeviceTimeout, match="no frame for"):
            for _ in range(200):
                session.poll()
        session.close()                 # what the supervisor does; then it retries

        def reopened() -> bool:
            try:
                session.open()
            except NoSignal:
                session.close()
                return False
            return True

        wait_for(reopened, 3.0, "the signal to return")
        frames = collect(session, 2)
    finally:
        session.close()
    assert any(f.error for f in frames)
    assert session.status.error_frames >= 1


class ScriptedSource:
    """A FrameSource that hands out the buffers a test scripts (for driver behaviours the
    twin does not show: SOE stamps, scaling grabbers, short buffers, lost fields)."""

    def __init__(self, fmt, crop, buffers) -> None:
        self.fmt, self.crop, self.buffers = fmt, crop, list(buffers)
        self.requeued = 0

    def open(self):
        from drivers.video.source import DeviceInfo
        return DeviceInfo("scripted", "scripted grabber", "test", ("Composite0",), True)

    def set_input(self, index): ...
    def set_standard(self, std_id): ...

    def query_standard(self):
        return 0xFF

    def set_format(self, request):
        return self.fmt

    def crop_capability(self):
        return self.crop

    def start(self, buffers):
        return buffers

    def dequeue(self, timeout_s):
        return self.buffers.pop(0) if self.buffers else None

    def requeue(self, buffer):
        self.requeued += 1

    def stop(self): ...
    def close(self): ...


def _buffer(index, sequence, ts_ns, field, data, flags=None):
    from drivers.video import source as v
    if flags is None:
        flags = v.BUF_FLAG_TIMESTAMP_MONOTONIC | v.BUF_FLAG_TSTAMP_SRC_EOF
    return v.CapturedBuffer(index, memoryview(data), len(data), sequence, ts_ns, flags, field)


def _scripted(fmt, crop, buffers, **settings):
    source = ScriptedSource(fmt, crop, buffers)
    session = FramegrabberSession(lambda: source, GrabberSettings(exposure_s=EXPOSURE_S,
                                                                  **settings),
                                  "cam", threading.Event())
    session.open()
    out = []
    for _ in range(len(source.buffers) + 1):
        out.extend(m.value for m in session.poll())
    session.close()
    return out, session


def _pal_crop(width=720, aspect=Fraction(54, 59)):
    from drivers.video.source import CropCapability, Rect
    return CropCapability(Rect(0, 0, width, 576), Rect(0, 0, width, 576), aspect)


def test_soe_stamps_are_the_start_of_exposure_itself():
    from drivers.video import source as v
    fmt = v.CaptureFormat(720, 576, "GREY", v.FIELD_INTERLACED, 720, 720 * 576)
    soe = v.BUF_FLAG_TIMESTAMP_MONOTONIC | v.BUF_FLAG_TSTAMP_SRC_SOE
    t = 10**12
    frames, _ = _scripted(fmt, _pal_crop(), [_buffer(0, 0, t, v.FIELD_INTERLACED,
                                                     bytes(720 * 576), soe)],
                          square_pixels="none", deinterlace="fields")
    assert [(f.field, f.stamp_mono_ns - t) for f in frames] == [("top", 0),
                                                                 ("bottom", 20_000_000)]


def test_a_scaling_grabber_changes_the_pixel_aspect():
    """bttv: a 4 fsc line (CROPCAP 1135/944 over 922 samples) scaled to 768: the pixels'
    aspect is CROPCAP's times the scale, and crop702 has no known window for it."""
    from drivers.video import source as v
    from drivers.video.source import CropCapability, Rect
    crop = CropCapability(Rect(0, 0, 922, 576), Rect(0, 0, 922, 576), Fraction(1135, 944))
    fmt = v.CaptureFormat(768, 576, "GREY", v.FIELD_INTERLACED, 768, 768 * 576)
    buf = [_buffer(0, 0, 10**12, v.FIELD_INTERLACED, bytes(768 * 576))]
    frames, _ = _scripted(fmt, crop, buf, width=768, square_pixels="none")
    assert frames[0].pixel_aspect == Fraction(1135, 944) * Fraction(768, 922)
    k = frames[0].intrinsics
    assert k.fx / k.fy == pytest.approx(float(Fraction(1135, 944) * Fraction(768, 922)))
    with pytest.raises(FormatRefused, match="stretch or none"):
        _scripted(fmt, crop, buf, width=768, square_pixels="crop702")
    stretched, _ = _scripted(fmt, crop, buf, width=768, square_pixels="stretch")
    assert stretched[0].pixel_aspect == 1
    tall = v.CaptureFormat(720, 480, "GREY", v.FIELD_INTERLACED, 720, 720 * 480)
    with pytest.raises(FormatRefused, match="480 lines granted"):
        _scripted(tall, _pal_crop(), [], square_pixels="none")


def test_short_buffers_are_counted_and_skipped():
    from drivers.video import source as v
    fmt = v.CaptureFormat(720, 576, "GREY", v.FIELD_INTERLACED, 720, 720 * 576)
    bufs = [_buffer(0, 0, 10**12, v.FIELD_INTERLACED, bytes(1000)),
            _buffer(1, 1, 10**12 + 40_000_000, v.FIELD_INTERLACED, bytes(720 * 576))]
    frames, session = _scripted(fmt, _pal_crop(), bufs, square_pixels="none")
    assert [f.sequence for f in frames] == [1]
    assert session.stats("cam").extra["short_buffers"] == 1


def test_a_lost_alternate_partner_is_a_dropped_frame_when_weaving():
    from drivers.video import source as v
    fmt = v.CaptureFormat(720, 288, "GREY", v.FIELD_ALTERNATE, 720, 720 * 288)
    t = 10**12
    field = bytes(720 * 288)
    bufs = [_buffer(0, 0, t + 20_000_000, v.FIELD_TOP, field),
            _buffer(1, 0, t + 40_000_000, v.FIELD_BOTTOM, field),
            _buffer(2, 1, t + 60_000_000, v.FIELD_TOP, field),        # its bottom is lost
            _buffer(3, 2, t + 100_000_000, v.FIELD_TOP, field),
            _buffer(4, 2, t + 120_000_000, v.FIELD_BOTTOM, field)]
    frames, session = _scripted(fmt, _pal_crop(), bufs, field="alternate",
                                square_pixels="none")
    assert [(f.sequence, f.gap) for f in frames] == [(0, 0), (2, 1)]
    assert session.status.dropped == 1


def test_untouched_yuv_keeps_ros_names_and_field_geometry_is_absolute():
    from drivers.video import source as v
    for fourcc, name in (("YUYV", "yuv422_yuy2"), ("UYVY", "yuv422")):
        fmt = v.CaptureFormat(720, 576, fourcc, v.FIELD_INTERLACED, 1440, 1440 * 576)
        bufs = [_buffer(0, 0, 10**12, v.FIELD_INTERLACED, bytes(1440 * 576))]
        frames, _ = _scripted(fmt, _pal_crop(), bufs, fourcc=fourcc, encoding="yuv422",
                              square_pixels="none", deinterlace="fields")
        top, bottom = frames
        assert top.encoding == name and top.width == 720 and top.image.shape == (288, 1440)
        # a raw field: half the lines, pixels twice as tall; rows 2i (top), 2i + 1 (bottom)
        assert top.intrinsics.fy == pytest.approx(6.0 * 288 / 4.8)
        assert top.intrinsics.fx == pytest.approx(6.0 * 576 / 4.8 * 54 / 59)
        assert (top.intrinsics.cy, bottom.intrinsics.cy) == (143.75, 143.25)
        assert top.pixel_aspect == Fraction(108, 59)


def test_crop704_is_the_mpeg_convention():
    from drivers.video import source as v
    fmt = v.CaptureFormat(720, 576, "GREY", v.FIELD_INTERLACED, 720, 720 * 576)
    bufs = [_buffer(0, 0, 10**12, v.FIELD_INTERLACED, bytes(720 * 576))]
    frames, _ = _scripted(fmt, _pal_crop(), bufs, square_pixels="crop704")
    assert frames[0].image.shape == (576, 768)
    assert frames[0].pixel_aspect == Fraction(54, 59) * Fraction(12, 11)
