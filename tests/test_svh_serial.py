"""SVH serial protocol pieces: framing, checksums, index, parser, payloads, parameter sets, ticks."""

import struct
from dataclasses import astuple

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware import svh
from hardware.svh_serial import protocol as p
from hardware.svh_serial.framing import (
    FRAME_BYTES,
    FrameParser,
    IndexCounter,
    checksums,
    encode_frame,
    make_address,
)
from hardware.svh_serial.homing import DEFAULT_HOME, RESET_ORDER, TickMap


def test_set_target_frame_matches_the_reference_bytes():
    frame = encode_frame(7, make_address(p.Cmd.SET_CONTROL_COMMAND, 2), p.pack_target(1000))
    assert frame == bytes([0x4C, 0xAA, 7, 0x21, 0x40, 0x00, 0xE8, 0x03, 0, 0]) + bytes(60) + bytes([0xEB, 0xEB])
    assert len(frame) == FRAME_BYTES == 72


def test_controller_state_checksums_match_the_reference():
    payload = p.ControllerState(0x1F, 0x1F, 0x0208, 0x0208, 1, 1).pack()
    assert checksums(payload) == (0x54, 0x00)
    assert checksums(payload + bytes(52)) == (0x54, 0x00)


def test_index_counts_mod_255_and_restarts():
    c = IndexCounter()
    seen = [c.next() for _ in range(600)]
    assert seen[:3] == [0, 1, 2] and seen[254] == 254 and seen[255] == 0 and max(seen) == 254
    c.reset()
    assert c.next() == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 254), st.integers(0, 255), st.binary(max_size=64), st.binary(max_size=20)),
                min_size=1, max_size=6),
       st.integers(1, 50))
def test_parser_recovers_every_frame_between_junk_at_any_chunking(items, chunk):
    stream, expected = b"", []
    for index, address, payload, junk in items:
        junk = junk.replace(b"\x4c", b"\x00")  # junk that cannot start a frame
        stream += junk + encode_frame(index, address, payload)
        expected.append((index, address, payload + bytes(64 - len(payload))))
    parser = FrameParser()
    got = []
    for k in range(0, len(stream), chunk):
        got += parser.feed(stream[k : k + chunk])
    assert [(f.index, f.address, f.payload) for f in got] == expected
    assert parser.bad_checksum == 0 and parser.skipped_bytes == sum(len(j.replace(b"\x4c", b"\x00")) for *_, j in items)


def test_parser_drops_and_counts_a_bad_checksum_then_reads_the_next_frame():
    good = encode_frame(1, 0x02, bytes(range(64)))
    bad = bytearray(encode_frame(2, 0x02, bytes(range(64))))
    bad[-2] ^= 1
    parser = FrameParser()
    frames = parser.feed(bytes(bad) + good)
    assert [f.index for f in frames] == [1]
    assert (parser.bad_checksum, parser.frames_ok) == (1, 1)


def test_parser_rejects_an_absurd_length_and_resynchronises():
    bad = bytearray(encode_frame(3, 0x02, b""))
    bad[4:6] = b"\xff\xff"
    parser = FrameParser()
    frames = parser.feed(bytes(bad) + encode_frame(4, 0x02, b""))
    assert [f.index for f in frames] == [4] and parser.bad_length == 1


def test_zero_length_frame_consumes_one_data_byte():
    raw = bytes([0x4C, 0xAA, 9, 0x08, 0, 0, 0x00, 0, 0])
    frames = FrameParser().feed(raw)
    assert len(frames) == 1 and frames[0].payload == b"" and frames[0].command == 0x08


def test_payloads_round_trip_and_short_ones_raise():
    pos = np.arange(9) * 1000 - 4000
    cur = np.arange(9) * 7 - 30
    raw = p.pack_feedback_all(pos, cur)
    assert len(raw) == 54 and raw[:4] == struct.pack("<i", -4000)
    got_pos, got_cur = p.unpack_feedback_all(raw)
    np.testing.assert_array_equal(got_pos, pos)
    np.testing.assert_array_equal(got_cur, cur)
    s = p.default_parameters().position[3]
    back = p.PositionSettings.unpack(s.pack() + bytes(24))
    assert astuple(back) == pytest.approx(astuple(s), rel=1e-7)  # float32 on the wire
    fw = p.FirmwareInfo("SVH ", 2, 3, "text")
    assert p.FirmwareInfo.unpack(fw.pack()) == fw
    with pytest.raises(p.ProtocolError, match="expected at least 54 payload bytes, got 53"):
        p.unpack_feedback_all(raw[:53])


def test_parameter_set_by_firmware_version():
    assert p.parameters_for_firmware(2, 3).name == "2.1"
    assert p.parameters_for_firmware(2, 1).name == "2.1"
    assert p.parameters_for_firmware(2, 0).name == "0.0"
    assert p.parameters_for_firmware(1, 5).name == "1.2"
    assert p.parameters_for_firmware(0, 9).name == "default"
    assert p.parameters_for_firmware(6, 0).name == "default"
    s21 = p.parameters_for_firmware(2, 3)
    assert [c.wmx for c in s21.current] == [605, 605, 360, 688, 360, 350, 360, 360, 500]
    assert (s21.position[8].kp, s21.position[8].ki, s21.position[8].kd) == (1.0, 0.36, 4000)
    d, s12 = p.default_parameters(), p.parameters_for_firmware(1, 2)
    assert d.current[1].kp == 1.0 and s12.current[1].kp == 0.6 and s12.position[1].ki == 0.0
    assert d.reset_position(0).dwmx == pytest.approx(0.2 * 65000)


def test_tick_map_against_the_published_factors():
    stop = np.array([1000, -500, 20, 7, 0, 3, -9, 11, 12345])
    tm = TickMap(DEFAULT_HOME, stop)
    np.testing.assert_allclose(tm.ticks2rad, svh.RAD_PER_TICK, rtol=2e-3)
    np.testing.assert_array_equal(tm.to_ticks(np.zeros(9)),
                                  stop + [h.max_offset if h.direction > 0 else h.min_offset for h in DEFAULT_HOME])
    ticks_full = tm.to_ticks(tm.upper_rad)
    np.testing.assert_allclose(ticks_full, stop + [h.min_offset if h.direction > 0 else h.max_offset for h in DEFAULT_HOME],
                               atol=1)
    q = np.linspace(0.05, 0.5, 9)
    assert (np.abs(tm.to_rad(tm.to_ticks(q)) - q) <= np.abs(tm.ticks2rad)).all()
    assert tm.in_range(tm.to_ticks(q)).all() and not tm.in_range(tm.to_ticks(q + 2.0)).any()
    assert (tm.to_rad(tm.base + np.sign(-tm.ticks2rad).astype(int) * 100) == 0).all()  # below zero reads 0
    assert sorted(RESET_ORDER) == list(range(9))
