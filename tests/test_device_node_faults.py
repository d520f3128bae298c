"""A device node whose real driver fails mid-stream (the uhex-can driver against its
emulator over python-can's udp_multicast bus) keeps running in its safe state: the loop
never ends on a HardwareError, the failure is counted, the operator gets zero torque, and
the node uses the device again once it answers."""

import time

import numpy as np
import pytest

from hardware import uhex
from hardware.clock import WallClock
from hardware.registry import open_exo_driver
from hardware.uhex_can import UHexEmulator
from sim_backend.sim_exo import SimExo
from teleop.bus import LocalBus, codec, topics
from teleop.nodes.exo_node import ExoNode, ExoNodeConfig
from tests.device_helpers import wait_for
from tests.test_uhex_can_driver import _bus_args, _config

pytestmark = pytest.mark.timeout(60)


def _send_torque(bus, tau):
    bus.publisher(topics.EXO_MOTOR_COMMANDS).put(
        codec.encode(codec.JOINT_STATE, codec.joint_state(uhex.ACTUATOR_FULL_NAMES, effort=tau)))


def _run(node, bus, tau, duration_s):
    t_end = time.perf_counter() + duration_s
    while time.perf_counter() < t_end:
        _send_torque(bus, tau)
        node.step()
        time.sleep(0.002)


def test_exo_node_survives_a_silent_device_with_zero_torque_and_recovers():
    args = _bus_args()
    emu = UHexEmulator(SimExo(), state_hz=200, **args).start()
    bus, clock = LocalBus(), WallClock()
    node = ExoNode(open_exo_driver("uhex-can", config=_config(args)), bus, clock,
                   ExoNodeConfig(rate_hz=500.0, publish_hz=100.0, command_timeout_s=0.5))
    try:
        tau = np.full(5, 0.1)
        _run(node, bus, tau, 0.3)
        assert node.read_errors.total == 0
        assert wait_for(lambda: np.allclose(emu.applied_nm, tau, atol=1e-3), 1.0)  # the force is felt
        emu.stop_answering()
        _run(node, bus, tau, 1.2)  # the driver's state timeout is 0.4 s: errors from then on
        assert node.read_errors.total > 0, "a silent device must be counted"
        assert node.counters()["read_errors"] == node.read_errors.total
        assert "ConnectionLostError" in node.read_errors.counts
        np.testing.assert_array_equal(node.last_torque_nm, 0.0)  # safe state: no torque
        assert wait_for(lambda: not emu.applied_nm.any(), 1.0)  # and the device applies none
        emu.resume()
        t_end = time.perf_counter() + 3.0
        while time.perf_counter() < t_end and not np.allclose(node.last_torque_nm, tau):
            _run(node, bus, tau, 0.05)
        np.testing.assert_allclose(node.last_torque_nm, tau)  # the device is used again
        _run(node, bus, tau, 0.5)  # the emulator's stream settles
        settled = node.read_errors.total
        cycles = node.cycles
        _run(node, bus, tau, 0.3)
        assert node.read_errors.total - settled <= 0.05 * (node.cycles - cycles)
        assert wait_for(lambda: np.allclose(emu.applied_nm, tau, atol=1e-3), 1.0)
    finally:
        node.close()
        emu.close()
