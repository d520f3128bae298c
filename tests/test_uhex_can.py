"""U-HEx CAN frames: the DBC's layout and scales, the CRC, encode/decode and rejections."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import uhex
from hardware.uhex_can import codec


def test_crc8_is_sae_j1850():
    assert codec.crc8(b"123456789") == 0x4B  # the catalogue's check value of CRC-8/SAE-J1850
    assert codec.crc8(b"") == 0x00


def test_the_dbc_declares_every_joint_motor_and_command_with_its_scale():
    db = codec.database()
    joint_signals = {s.name: s for n in codec.JOINT_FRAMES for s in db.get_message_by_name(n).signals}
    assert [j for j in uhex.JOINT_NAMES if j in joint_signals] == list(uhex.JOINT_NAMES)
    assert {(joint_signals[j].scale, joint_signals[j].unit, joint_signals[j].length) for j in uhex.JOINT_NAMES} == {
        (0.0001, "rad", 16)}
    for n in codec.MOTOR_FRAMES:
        m = {s.name: s for s in db.get_message_by_name(n).signals}
        assert (m["Position"].scale, m["Velocity"].scale, m["Current"].scale) == (0.0001, 0.001, 0.001)
        assert (m["Position"].unit, m["Velocity"].unit, m["Current"].unit) == ("rad", "rad/s", "A")
    cmd = {s.name: s for s in db.get_message_by_name(codec.TORQUE_CMD).signals}
    assert all(cmd[t].scale == 0.001 and cmd[t].unit == "N.m" for t in codec.TORQUE_SIGNALS)
    assert [hex(codec.frame_id(n)) for n in (codec.ENABLE, codec.FAULT, codec.TORQUE_CMD, codec.HEARTBEAT)] == [
        "0x80", "0x81", "0x200", "0x700"]
    assert all(m.length == 8 for m in db.messages)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-0.5, 0.5), min_size=5, max_size=5), st.integers(0, 15))
def test_torque_command_round_trips_to_the_signal_resolution(tau, counter):
    fid, data = codec.encode(codec.TORQUE_CMD, {**dict(zip(codec.TORQUE_SIGNALS, tau)), "Counter": counter})
    name, v = codec.decode(fid, data)
    assert name == codec.TORQUE_CMD and v["Counter"] == counter
    np.testing.assert_allclose([v[s] for s in codec.TORQUE_SIGNALS], tau, atol=5e-4 + 1e-12)


def test_hand_computed_joint_frame_bytes():
    fid, data = codec.encode("UHEX_JOINTS_1", {"Thumb_CMC_Flexion": 0.5, "Thumb_CMC_Abduction": -0.0001,
                                              "Thumb_MCP_Flexion": 0.0, "Sample": 7})
    assert fid == 0x100
    assert data[:7] == bytes([0x88, 0x13, 0xFF, 0xFF, 0x00, 0x00, 0x07])  # 5000 and -1, little-endian
    assert data[7] == codec.crc8(bytes([0x00]) + data[:7])


@pytest.mark.parametrize("mutate, reason", [
    (lambda fid, d: (fid, d[:5]), "length"),
    (lambda fid, d: (fid, d[:7] + bytes([d[7] ^ 1])), "crc"),
    (lambda fid, d: (fid, bytes([d[0] ^ 4]) + d[1:]), "crc"),
    (lambda fid, d: (0x101, d), "crc"),  # the right bytes under another frame's id
    (lambda fid, d: (0x1FF, d), "unknown_id"),
])
def test_bad_frames_are_rejected_with_their_reason(mutate, reason):
    fid, data = codec.encode("UHEX_JOINTS_1", {"Thumb_CMC_Flexion": 0.5, "Thumb_CMC_Abduction": 0.1,
                                              "Thumb_MCP_Flexion": 0.2, "Sample": 1})
    with pytest.raises(codec.FrameError) as info:
        codec.decode(*mutate(fid, data))
    assert info.value.reason == reason


def test_docs_list_every_dbc_signal_with_its_scale_offset_and_unit():
    from pathlib import Path

    rows = [line.split("|")[1:-1] for line in (Path(__file__).parents[1] / "docs" / "devices.md").read_text().splitlines()
            if line.startswith("| UHEX_")]
    documented = {(r[0].strip(), r[3].strip()): (float(r[6]), float(r[7]), r[9].strip()) for r in rows}
    expected = {(m.name, s.name): (s.scale, s.offset, s.unit or "–")
                for m in codec.database().messages for s in m.signals}
    assert documented == expected
