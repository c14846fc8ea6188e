import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from acquisition import fast_cdr, messages

names = st.lists(st.text(min_size=0, max_size=12), max_size=3)
floats = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(stamp=st.integers(0, (2**31 - 1) * 10**9), frame=st.text(max_size=10), joint_names=names,
       data=st.data())
def test_joint_state_bytes_match_rosbags(stamp, frame, joint_names, data):
    n = len(joint_names)
    positions = data.draw(st.lists(floats, min_size=n, max_size=n))
    velocities = data.draw(st.lists(floats, min_size=0, max_size=n))
    reference = messages.serialize(messages.TYPESTORE.types[messages.JOINT_STATE](
        header=messages.header(stamp, frame), name=joint_names,
        position=np.array(positions, dtype=np.float64),
        velocity=np.array(velocities, dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64)), messages.JOINT_STATE)
    assert fast_cdr.joint_state(stamp, frame, joint_names, positions, velocities) == reference


def test_a_decoder_reads_it_back():
    payload = fast_cdr.joint_state(1_700_000_000_123_456_789, "base_link", ["left_wheel"],
                                   [12.5], [-3.25])
    message = messages.deserialize(payload, messages.JOINT_STATE)
    assert list(message.name) == ["left_wheel"] and message.header.frame_id == "base_link"
    assert message.position[0] == 12.5 and message.velocity[0] == pytest.approx(-3.25)
    assert messages.stamp_ns(message.header) == 1_700_000_000_123_456_789
