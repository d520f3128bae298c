"""The svh-serial driver against the SVH emulator on a pty: connect, homing, clipping, faults.

Every read has a timeout (the link's reply timeout, the driver's ``lost_after_s``) and every
test a pytest-timeout, so a fault can never hang the suite.
"""

import time

import numpy as np
import pytest

from hardware import svh
from hardware.driver import DriverState
from hardware.errors import ConnectionLostError
from hardware.registry import open_hand_driver
from hardware.svh_serial import (
    KinematicPlant,
    SvhEmulator,
    SvhSerialConfig,
    SvhSerialHand,
    random_stops,
)
from hardware.svh_serial.homing import DEFAULT_HOME
from hardware.types import HandCommand
from tests.device_helpers import first_error, succeeds, wait_for

pytestmark = pytest.mark.timeout(60)

FAST = dict(speed_gain_per_s=100.0)  # fingers 25x faster than the real hand: homing in about 1 s


def _emulator(seed: int, **plant_kw) -> SvhEmulator:
    lo, hi = random_stops(np.random.default_rng(seed))
    return SvhEmulator(KinematicPlant(lo, hi, seed=seed, **{**FAST, **plant_kw})).start()


def _true_stops(emu: SvhEmulator) -> np.ndarray:
    plant = emu.device.plant
    return np.where([h.direction > 0 for h in DEFAULT_HOME], plant.stop_hi, plant.stop_lo)



@pytest.fixture
def homed():
    emu = _emulator(7)
    drv = SvhSerialHand(SvhSerialConfig(port=emu.path, reply_timeout_s=0.05, lost_after_s=0.3))
    drv.connect()
    drv.home()
    yield drv, emu
    drv.disconnect()
    emu.close()


@pytest.mark.parametrize("seed", [1, 2])
def test_homing_finds_every_hard_stop_from_a_random_start_and_ends_idle(seed):
    with _emulator(seed) as emu:
        start = emu.device.plant.position_ticks.copy()
        drv = open_hand_driver("svh-serial", config=SvhSerialConfig(port=emu.path))
        assert isinstance(drv, SvhSerialHand)
        drv.connect()
        assert drv.firmware.major == 2 and drv.params.name == "2.1"
        drv.home()
        try:
            stops = _true_stops(emu)
            assert not np.any(start == stops)  # the fingers did start away from the stops
            np.testing.assert_array_equal(drv.tick_map.stop_ticks, stops)
            # Every channel ends enabled, holding its idle position.
            plant = emu.device.plant
            assert emu.device.enabled().all() and emu.device.state.pwm_reset == 0x3FF
            idle = drv.tick_map.idle_ticks
            assert wait_for(lambda: np.all(np.abs(plant.position_ticks - idle) < 1000))
            q_idle = np.array([(h.idle_offset - h.base_offset) * h.ticks2rad for h in DEFAULT_HOME])
            np.testing.assert_allclose(drv.read().channel_position_rad, q_idle, atol=1000 * np.abs(drv.tick_map.ticks2rad).max())
            assert emu.device.commands["SET_CURRENT_SETTINGS"] >= 18  # connect (9) and the parameter set (9)
            # The normal (not the homing) position settings are in force after homing.
            assert [s.dwmx for s in emu.device.position] == [s.dwmx for s in drv.params.position]
        finally:
            drv.disconnect()
        assert drv.state is DriverState.DISCONNECTED and not emu.device.enabled().any()


def test_targets_move_the_fingers_and_out_of_range_ones_are_clipped_never_sent(homed):
    drv, emu = homed
    target = np.array([0.5, 0.4, 0.9, 0.6, 2.0, -0.3, 0.5, 0.5, 0.3])
    applied = drv.write(HandCommand(channel_target_rad=target))
    assert applied.clipped.tolist() == [False] * 4 + [True, True] + [False] * 3
    assert applied.values[4] == drv.channel_upper_rad()[4] == 1.33 and applied.values[5] == 0.0
    assert drv.n_clipped_commands == 1
    tm = drv.tick_map
    assert wait_for(lambda: np.array_equal(emu.device.target_ticks, tm.to_ticks(applied.values)))
    assert tm.in_range(emu.device.target_ticks).all()  # the hand never got a target outside its range
    assert wait_for(lambda: np.allclose(drv.read().channel_position_rad, applied.values, atol=2e-3))
    s = drv.read()
    np.testing.assert_allclose(s.channel_position_rad, tm.to_rad(emu.device.plant.position_ticks), atol=1e-3)
    np.testing.assert_allclose(s.joint_position_rad, svh.joint_positions_from_channels(s.channel_position_rad))
    assert s.channel_current_a.shape == (9,) and np.abs(s.channel_current_a).max() < 0.7


def test_force_limits_are_the_current_controllers_limits(homed):
    drv, emu = homed
    drv.set_current_limits_a(np.full(9, 0.25))
    assert [c.wmx for c in emu.device.current] == [250.0] * 9
    assert [c.wmn for c in emu.device.current] == [-250.0] * 9
    assert [c.wmx for c in drv.current_settings] == [250.0] * 9


def test_velocity_estimate_follows_the_motion(homed):
    drv, emu = homed
    drv.write(HandCommand(channel_target_rad=np.full(9, 0.5)))
    peak = np.zeros(9)
    t_end = time.perf_counter() + 0.5
    while time.perf_counter() < t_end:
        peak = np.maximum(peak, drv.read().channel_velocity_rad_s)
        time.sleep(0.002)
    assert (peak > 0.5).all()  # every channel moved toward 0.5 rad at several rad/s
    time.sleep(0.3)
    assert np.abs(drv.read().channel_velocity_rad_s).max() < 0.05


def _dropped(c: dict, *keys: str) -> int:
    return sum(c[k] if k in c else c["unexpected"].get(k, 0) for k in keys)


# A truncated reply is discarded after a silence, or swallows the next reply and fails its
# checksum; a reply sent after a later one is dropped as out of order (or late).
@pytest.mark.parametrize("kind, counters, at_least", [
    ("bad_checksum", ("bad_checksum",), 3), ("corrupt", ("bad_checksum",), 3), ("bad_length", ("bad_length",), 3),
    ("truncate", ("truncated", "bad_checksum"), 1), ("unknown_address", ("address", "index"), 3),
    ("out_of_order", ("index", "late"), 3), ("silent", ("timeouts",), 3), ("garbage", ("skipped_bytes",), 17),
])
def test_each_fault_is_counted_and_dropped_and_feedback_stays_true(homed, kind, counters, at_least):
    drv, emu = homed
    drv.write(HandCommand(channel_target_rad=np.full(9, 0.3)))
    before = _dropped(drv.counters(), *counters)
    emu.inject(kind, 3)
    assert wait_for(lambda: emu.faults[kind] == 0)
    assert wait_for(lambda: _dropped(drv.counters(), *counters) - before >= at_least, 1.0), drv.counters()
    # The stream went on: feedback is fresh and equals the device's true positions.
    assert wait_for(lambda: np.allclose(drv.read().channel_position_rad, 0.3, atol=2e-3))
    s = drv.read()
    np.testing.assert_allclose(s.channel_position_rad, drv.tick_map.to_rad(emu.device.plant.position_ticks), atol=1e-3)


def test_a_device_that_stops_answering_is_reported_and_the_hand_holds(homed):
    drv, emu = homed
    drv.write(HandCommand(channel_target_rad=np.full(9, 0.2)))
    assert wait_for(lambda: np.allclose(drv.read().channel_position_rad, 0.2, atol=2e-3))
    emu.stop_answering()
    error, after_s = first_error(drv.read)
    assert isinstance(error, ConnectionLostError) and "no valid feedback for 300 ms" in str(error)
    assert after_s < 1.0
    with pytest.raises(ConnectionLostError):
        drv.write(HandCommand(channel_target_rad=np.full(9, 0.6)))
    held = emu.device.target_ticks.copy()
    np.testing.assert_array_equal(held, drv.tick_map.to_ticks(np.full(9, 0.2)))  # holds the last target
    emu.resume()
    assert wait_for(lambda: succeeds(drv.read))  # the stream recovers by itself


def test_a_device_that_disappears_raises_and_disconnect_does_not_hang(homed):
    drv, emu = homed
    emu.disappear()
    assert wait_for(lambda: drv.link.lost_reason is not None, 2.0)
    with pytest.raises(ConnectionLostError, match="port closed or device gone"):
        drv.read()
    t0 = time.perf_counter()
    drv.disconnect()
    assert time.perf_counter() - t0 < 2.0 and drv.state is DriverState.DISCONNECTED


def test_connect_to_a_silent_port_fails_fast_with_a_clear_error():
    with _emulator(3) as emu:
        emu.stop_answering()
        drv = SvhSerialHand(SvhSerialConfig(port=emu.path, reply_timeout_s=0.01))
        t0 = time.perf_counter()
        with pytest.raises(ConnectionLostError, match="no answer to any of 28 frames"):
            drv.connect()
        assert time.perf_counter() - t0 < 2.0 and drv.state is DriverState.DISCONNECTED


def test_connect_retries_when_some_frames_are_lost():
    with _emulator(4) as emu:
        emu.inject("silent", 2)
        drv = SvhSerialHand(SvhSerialConfig(port=emu.path))
        drv.connect()
        try:
            assert drv.connect_attempts_used >= 2 and drv.link.timeouts >= 2  # (more on a loaded machine)
            assert emu.device.commands["GET_CONTROL_FEEDBACK"] == 9 * drv.connect_attempts_used
        finally:
            drv.disconnect()


def test_a_missing_port_is_a_clear_error():
    drv = SvhSerialHand(SvhSerialConfig(port="/dev/does-not-exist-svh"))
    with pytest.raises(Exception, match="cannot open the SVH serial port '/dev/does-not-exist-svh'.*dialout"):
        drv.connect()


def test_a_truncated_reply_is_discarded_after_a_silence_and_the_command_retried(homed):
    drv, emu = homed
    drv.stop_stream()
    emu.inject("truncate", 1)
    before = drv.link.truncated, drv.link.parser.bad_checksum
    reply = drv.send(0x00, 4)  # GET_CONTROL_FEEDBACK of channel 4: the first reply is cut
    # (when this thread was not scheduled for the whole reply timeout, the retry's reply
    # arrives glued to the cut one, and the pair fails its checksum instead)
    assert drv.link.truncated - before[0] + drv.link.parser.bad_checksum - before[1] == 1
    assert reply.channel == 4 and len(reply.payload) == 64
