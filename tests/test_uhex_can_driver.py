"""The uhex-can driver against the U-HEx emulator (driven by SimExo) over python-can's
``udp_multicast`` bus: states, torques, clipping, and every fault; nothing may hang."""

import random
import time

import can
import numpy as np
import pytest

from hardware import uhex
from hardware.driver import DriverState
from hardware.errors import ConnectionLostError, DeviceFaultError
from hardware.registry import open_exo_driver
from hardware.types import ExoCommand
from hardware.uhex_can import UHexCanConfig, UHexCanExo, UHexEmulator, codec
from sim_backend.sim_exo import SimExo
from tests.device_helpers import first_error, free_udp_port, succeeds, wait_for

pytestmark = pytest.mark.timeout(60)



def _bus_args() -> dict:
    """A multicast group and port of this test only (other tests run at the same time)."""
    return dict(channel=f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}",
                udp_port=free_udp_port())


def _config(bus: dict, **kw) -> UHexCanConfig:
    return UHexCanConfig(interface="udp_multicast", heartbeat_timeout_s=0.4,
                         state_timeout_s=0.4, connect_timeout_s=2.0, **bus, **kw)



@pytest.fixture
def pair():
    bus = _bus_args()
    emu = UHexEmulator(SimExo(), state_hz=200, **bus).start()
    drv = open_exo_driver("uhex-can", config=_config(bus))
    drv.connect()
    drv.home()
    yield drv, emu
    drv.disconnect()
    emu.close()


def _keep_commanding(drv, tau, duration_s: float):
    t_end = time.perf_counter() + duration_s
    while time.perf_counter() < t_end:
        drv.write(ExoCommand(motor_torque_nm=tau))
        time.sleep(0.004)


def test_states_are_the_plants_and_torques_reach_it(pair):
    drv, emu = pair
    assert isinstance(drv, UHexCanExo) and emu.state == codec.ENABLED
    tau = np.array([0.1, -0.2, 0.3, 0.05, -0.35])
    _keep_commanding(drv, tau, 0.3)
    np.testing.assert_allclose(emu.torque_nm, tau, atol=5e-4)
    np.testing.assert_allclose(emu.plant.read().motor_torque_nm, tau, atol=5e-4)  # the simulated actuators push
    s = drv.read()
    np.testing.assert_allclose(s.motor_torque_nm, tau, atol=2e-3)  # current x torque constant
    truth = emu.plant.read()
    np.testing.assert_allclose(s.joint_position_rad, truth.joint_position_rad, atol=0.05)  # one sample apart
    assert not np.allclose(s.joint_position_rad, 0.0)  # a relaxed hand, not zeros
    assert s.joint_position_rad.shape == (uhex.N_JOINTS,) and s.motor_velocity_rad_s.shape == (uhex.N_ACTUATORS,)
    assert drv.samples > 20 and set(drv.rejects) <= {"incomplete"} and drv.rejects["incomplete"] <= 1  # joined mid-sample


def test_torques_beyond_the_limits_are_clipped_and_reported(pair):
    drv, emu = pair
    applied = drv.write(ExoCommand(motor_torque_nm=[0.9, 0.0, -0.45, 0.2, 0.0]))
    assert applied.clipped.tolist() == [True, False, True, False, False]
    np.testing.assert_allclose(applied.values, [0.4, 0.0, -0.4, 0.2, 0.0])
    assert wait_for(lambda: np.allclose(emu.torque_nm, applied.values, atol=5e-4))


@pytest.mark.parametrize("kind, reason", [
    ("bad_crc", "crc"), ("corrupt", "crc"), ("truncated", "length"), ("unknown_id", "unknown_id"),
    ("out_of_order", "stale"),
])
def test_each_bad_frame_is_counted_and_dropped_and_states_stay_true(pair, kind, reason):
    drv, emu = pair
    emu.inject(kind, 3)
    assert wait_for(lambda: emu.faults[kind] == 0)
    assert wait_for(lambda: drv.rejects.get(reason, 0) >= (1 if kind == "out_of_order" else 3))
    s = drv.read()  # fresh: the next samples came through
    np.testing.assert_allclose(s.joint_position_rad, emu.plant.read().joint_position_rad, atol=0.05)


def test_a_device_fault_zeroes_the_torque_raises_and_clears_on_home(pair):
    drv, emu = pair
    _keep_commanding(drv, np.full(5, 0.2), 0.1)
    emu.raise_fault(code=1, actuators=0b00100)
    assert wait_for(lambda: drv.fault is not None)
    with pytest.raises(DeviceFaultError, match="OVERCURRENT on Middle_Actuator"):
        drv.read()
    with pytest.raises(DeviceFaultError):
        drv.write(ExoCommand(motor_torque_nm=np.full(5, 0.2)))
    np.testing.assert_array_equal(emu.applied_nm, np.zeros(5))
    drv.home()  # clears the fault, enables again
    assert emu.state == codec.ENABLED and drv.fault is None
    _keep_commanding(drv, np.full(5, 0.1), 0.1)
    np.testing.assert_allclose(emu.applied_nm, 0.1, atol=5e-4)


def test_a_device_that_stops_answering_is_reported_and_a_silent_host_gets_zero_torque(pair):
    drv, emu = pair
    _keep_commanding(drv, np.full(5, 0.2), 0.1)
    emu.stop_answering()
    error, after_s = first_error(drv.read)
    assert isinstance(error, ConnectionLostError), error
    assert "no heartbeat for 400 ms" in str(error) or "no complete state sample for 400 ms" in str(error)
    assert after_s < 1.5
    # The host stopped commanding: the device zeroes the torque after its command timeout.
    assert wait_for(lambda: not emu.applied_nm.any(), 1.0) and emu.command_timeouts >= 1
    emu.resume()
    assert wait_for(lambda: succeeds(drv.read))


def test_a_device_that_disappears_and_a_bus_that_goes_down_are_clear_errors(pair):
    drv, emu = pair
    emu.disappear()
    assert wait_for(lambda: not succeeds(drv.read), 1.0)
    with pytest.raises(ConnectionLostError, match="no (heartbeat|complete state)"):
        drv.read()
    drv.bus.shutdown()  # our side of the bus goes down
    assert wait_for(lambda: drv.lost_reason is not None, 1.0)
    with pytest.raises(ConnectionLostError, match="bus down"):
        drv.write(ExoCommand(motor_torque_nm=np.zeros(5)))
    t0 = time.perf_counter()
    drv.disconnect()
    assert time.perf_counter() - t0 < 2.0 and drv.state is DriverState.DISCONNECTED


def test_connect_without_a_device_fails_fast():
    drv = UHexCanExo(UHexCanConfig(interface="udp_multicast", connect_timeout_s=0.3, **_bus_args()))
    t0 = time.perf_counter()
    with pytest.raises(ConnectionLostError, match="no U-HEx heartbeat on udp_multicast"):
        drv.connect()
    assert time.perf_counter() - t0 < 1.5 and drv.state is DriverState.DISCONNECTED


def test_the_emulator_rejects_a_torque_command_with_a_bad_crc(pair):
    drv, emu = pair
    _keep_commanding(drv, np.full(5, 0.1), 0.05)
    fid, data = codec.encode(codec.TORQUE_CMD, {**dict.fromkeys(codec.TORQUE_SIGNALS, 0.3), "Counter": 1})
    drv.bus.send(can.Message(arbitration_id=fid, data=data[:7] + bytes([data[7] ^ 0x55]), is_extended_id=False))
    assert wait_for(lambda: emu.rejects["crc"] == 1)
    assert not np.allclose(emu.torque_nm, 0.3)


def test_joint_velocities_follow_a_moving_operator():
    bus = _bus_args()
    with UHexEmulator(SimExo(program="power_sphere"), state_hz=200, **bus):
        drv = UHexCanExo(_config(bus))
        drv.connect()
        drv.home()
        try:
            assert drv.state_hz == 200.0  # from the heartbeat
            q, v, k = [], [], []
            t_end = time.perf_counter() + 1.5
            while time.perf_counter() < t_end:
                s = drv.read()
                q.append(s.joint_position_rad), v.append(s.joint_velocity_rad_s), k.append(drv.latest_sample)
                drv.write(ExoCommand(motor_torque_nm=np.zeros(5)))
                time.sleep(0.005)
            q, v = np.array(q), np.array(v)
            moved = np.ptp(q, axis=0) > 0.1
            assert moved.sum() >= 4  # the program closes the fingers
            # Against an independent estimate: the angles' change over the run vs the integral of
            # the velocities over the device's time (Sample steps / StateRate).
            dt = (np.diff(k) % 256) / drv.state_hz
            integral = np.sum(0.5 * (v[1:] + v[:-1]) * dt[:, None], axis=0)
            np.testing.assert_allclose(integral[moved], (q[-1] - q[0])[moved], atol=0.1)
        finally:
            drv.disconnect()
