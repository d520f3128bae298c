"""teleop.bus.codec: CDR round trips, schema text checked with mcap_ros2's independent decoder,
malformed payloads rejected with a clear CodecError and counted."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap_ros2._dynamic import generate_dynamic

from teleop.bus import codec
from teleop.errors import CodecError, TeleopError

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
ros_text = st.text(alphabet=st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=200)
names_st = st.lists(st.text(alphabet=st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=12), max_size=20)
stamp_st = st.floats(min_value=0.0, max_value=2.0e9, allow_nan=False)


@st.composite
def joint_states(draw):
    names = draw(names_st)
    n = len(names)
    fields = [draw(st.one_of(st.just([]), st.lists(finite, min_size=n, max_size=n))) for _ in range(3)]
    return names, fields, draw(stamp_st)


def _other_decoder(msg_type: str):
    """mcap_ros2's own CDR decoder, generated from our schema text (not our code)."""
    return generate_dynamic(msg_type, codec.msgdef_text(msg_type))[msg_type]


@settings(max_examples=60, deadline=None)
@given(joint_states())
def test_joint_state_round_trip_and_independent_decode(case):
    names, (pos, vel, eff), stamp_s = case
    data = codec.encode(codec.JOINT_STATE, codec.joint_state(names, pos, vel, eff, stamp_s=stamp_s))
    back = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, data))
    assert back.names == tuple(names)
    np.testing.assert_array_equal(back.position, np.asarray(pos, dtype=float))
    np.testing.assert_array_equal(back.velocity, np.asarray(vel, dtype=float))
    np.testing.assert_array_equal(back.effort, np.asarray(eff, dtype=float))
    assert back.stamp_s == pytest.approx(stamp_s, abs=1e-9 * max(1.0, stamp_s))
    other = _other_decoder(codec.JOINT_STATE)(data)
    assert list(other.name) == list(names)
    assert list(other.position) == list(map(float, pos))
    assert list(other.effort) == list(map(float, eff))


@settings(max_examples=60, deadline=None)
@given(ros_text)
def test_string_round_trip_and_independent_decode(text):
    data = codec.encode(codec.STRING, codec.string_msg(text))
    assert codec.decode(codec.STRING, data).data == text
    assert _other_decoder(codec.STRING)(data).data == text


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=3, max_size=3), st.lists(finite, min_size=4, max_size=4), stamp_st,
       ros_text)
def test_pose_round_trip_and_independent_decode(pos, quat, stamp_s, frame):
    data = codec.encode(codec.POSE_STAMPED, codec.pose_stamped(pos, quat, stamp_s=stamp_s, frame_id=frame))
    p, q, t = codec.pose_arrays(codec.decode(codec.POSE_STAMPED, data))
    np.testing.assert_array_equal(p, pos)
    np.testing.assert_array_equal(q, quat)
    assert t == pytest.approx(stamp_s, abs=1e-9 * max(1.0, stamp_s))
    other = _other_decoder(codec.POSE_STAMPED)(data)
    assert other.header.frame_id == frame
    assert [other.pose.orientation.w, other.pose.orientation.x] == [quat[0], quat[1]]


def test_msgdef_text_has_dependencies_in_ros2msg_form():
    text = codec.msgdef_text(codec.JOINT_STATE)
    assert text.splitlines()[0] == "std_msgs/Header header"
    assert "=" * 80 + "\nMSG: std_msgs/Header\n" in text
    assert "MSG: builtin_interfaces/Time" in text
    assert "float64[] effort" in text


def test_stamp_split_into_sec_and_nanosec():
    msg = codec.joint_state(["a"], [1.0], stamp_s=12.999999999_9)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (13, 0)
    msg = codec.joint_state(["a"], [1.0], stamp_s=3.25)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 250_000_000)
    with pytest.raises(CodecError, match="stamp_s"):
        codec.joint_state(["a"], stamp_s=float("nan"))


def _valid_js() -> bytes:
    return codec.encode(codec.JOINT_STATE, codec.joint_state(["a", "b"], [1.0, 2.0], [], [0.5, 0.25]))


@pytest.mark.parametrize(
    "payload, match",
    [
        (b"", "encapsulation header"),
        (b"\x07\x07\x00\x00abcdefgh", "encapsulation header"),
        (_valid_js()[:-3], "malformed"),
        (_valid_js()[:9], "malformed"),
        (_valid_js() + b"\x00" * 8, "malformed"),
        (b"\x00\x01\x00\x00" + bytes(range(256)), "malformed"),
        (codec.encode(codec.STRING, codec.string_msg("not a joint state")), "malformed"),
    ],
    ids=["empty", "bad-header", "truncated", "truncated-head", "trailing", "garbage", "wrong-type"],
)
def test_malformed_payloads_raise_codec_error(payload, match):
    with pytest.raises(CodecError, match=match) as info:
        codec.decode(codec.JOINT_STATE, payload)
    assert isinstance(info.value, TeleopError)
    assert "sensor_msgs/msg/JointState" in str(info.value)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_anything_but_codec_error(data):
    try:
        msg = codec.decode(codec.JOINT_STATE, data)
    except CodecError:
        return
    # A lucky valid encoding must then round-trip exactly.
    assert codec.encode(codec.JOINT_STATE, msg) == data


def test_bad_arguments_are_explained():
    with pytest.raises(CodecError, match="unknown ROS 2 message type"):
        codec.decode("sensor_msgs/msg/NoSuch", _valid_js())
    with pytest.raises(CodecError, match="cannot encode a 'std_msgs/msg/String' as"):
        codec.encode(codec.JOINT_STATE, codec.string_msg("x"))
    with pytest.raises(CodecError, match="expected 0 or 2 values"):
        codec.joint_state(["a", "b"], [1.0, 2.0, 3.0])
    with pytest.raises(CodecError, match="must be bytes"):
        codec.decode(codec.STRING, "text")
    with pytest.raises(CodecError, match="NUL"):
        codec.string_msg("a\x00b")
    with pytest.raises(CodecError, match="NUL"):
        codec.joint_state(["a\x00"], [1.0])
    with pytest.raises(CodecError, match=r"pos_m \(3,\)"):
        codec.pose_stamped([0, 0], [1, 0, 0, 0])


def test_reject_counter_counts_and_limits_logging(caplog):
    rc = codec.RejectCounter(logging.getLogger("test.reject"), log_first=2, log_every=10)
    with caplog.at_level(logging.WARNING, logger="test.reject"):
        for i in range(25):
            rc.reject("exograsp/hand/commands", f"bad #{i}")
        rc.reject("other", "x")
    assert rc.counts["exograsp/hand/commands"] == 25 and rc.total == 26
    assert rc.last_error == "x"
    # 2 first + the 10th and 20th of the first reason, 1 of the second.
    assert len(caplog.records) == 5


def test_events_are_json_in_strings():
    event = {"kind": "episode_start", "stamp_s": 1.5, "episode": 3}
    data = codec.encode(codec.STRING, codec.string_msg(json.dumps(event)))
    assert json.loads(codec.decode(codec.STRING, data).data) == event


def test_lone_surrogates_are_refused_with_a_codec_error():
    with pytest.raises(codec.CodecError, match="cannot encode"):
        codec.encode(codec.STRING, codec.string_msg("\ud800"))
