"""Safety limits and the latched e-stop: the pure guards (node wiring: test_safety_nodes.py)."""

from __future__ import annotations

import numpy as np
import pytest

from hardware import svh
from teleop.safety import EStop, ExoGuard, ExoLimits, HandGuard, HandLimits


def test_hand_targets_are_clipped_and_slewed_whatever_the_command():
    guard = HandGuard(HandLimits(target_slew_rad_s=2.0))
    here = np.full(svh.N_CHANNELS, 0.3)
    target, events = guard.target(np.full(svh.N_CHANNELS, 5.0), here, -1e-3)  # far out of range
    np.testing.assert_allclose(target, here)  # the first target: where the hand is
    assert {(e["action"], e["state"]) for e in events} == {("position_limit", "start"), ("velocity_limit", "start")}
    target, events = guard.target(np.full(svh.N_CHANNELS, 5.0), here, 0.0)
    np.testing.assert_allclose(target, here + 2e-3)  # one slew step (2 rad/s for 1 ms)
    assert events == []  # still limited: reported once, when it started
    for i in range(2000):
        target, events = guard.target(np.full(svh.N_CHANNELS, 5.0), here, 1e-3 * i)
        assert events == [] or all(e["state"] == "end" for e in events)
    np.testing.assert_allclose(target, svh.CHANNEL_UPPER_RAD)  # reached the range, never beyond
    target, events = guard.target(svh.CHANNEL_UPPER_RAD - 1e-3, here, 3.0)  # in range, within a slew step
    assert {(e["action"], e["state"]) for e in events} == {("position_limit", "end")}
    assert events[0]["cycles"] == 2002
    free = HandGuard()  # the default: clipped to the ranges, no slew
    np.testing.assert_allclose(free.target(np.full(9, 5.0), here, 0.0)[0], svh.CHANNEL_UPPER_RAD)


def test_hand_overcurrent_for_fault_cycles_latches_the_estop():
    guard = HandGuard(HandLimits(fault_cycles=3))
    current = np.zeros(svh.N_CHANNELS)
    current[2] = 1.1 * svh.CURRENT_LIMIT_A[2]
    still = np.zeros(svh.N_CHANNELS)
    assert guard.check(still, current, still, 0.0) == [] and guard.check(still, current, still, 0.001) == []
    (event,) = guard.check(still, current, still, 0.002)
    assert event["action"] == "estop" and "[2]" in event["reason"] and guard.estop.latched
    fast = HandGuard(HandLimits(fault_cycles=1))
    assert fast.check(np.full(9, 25.0), still, still, 0.0)[0]["action"] == "estop"  # a runaway channel
    frozen = guard.freeze(np.full(9, 0.2))
    target, _ = guard.target(np.full(9, 0.9), np.full(9, 0.25), 0.003)
    np.testing.assert_array_equal(target, frozen)  # latched: the hand holds where it was


def test_exo_torques_are_limited_and_zero_when_stopped():
    guard = ExoGuard(ExoLimits(torque_max_nm=(0.3,) * 5, position_max_rad=1.0))
    q, v = np.array([0.5, 1.2, 0.5, 0.5, 0.5]), np.zeros(5)
    tau, events = guard.torque_nm([1.0, 0.2, -1.0, 0.1, 0.0], q, v, 0.0)
    np.testing.assert_allclose(tau, [0.3, 0.0, -0.3, 0.1, 0.0])  # clipped; no push beyond the range
    assert {e["action"] for e in events} == {"torque_limit", "position_limit"}
    tau, events = guard.torque_nm([0.1] * 5, q, np.array([0, 0, 40.0, 0, 0]), 0.001)  # a runaway
    assert tau.tolist() == [0.0] * 5 and events[0]["action"] == "estop" and guard.estop.latched
    tau, _ = guard.torque_nm([0.1] * 5, q, v, 0.002)
    assert tau.tolist() == [0.0] * 5  # latched until reset
    assert guard.estop.reset(0.003, "operator")["action"] == "reset"
    assert guard.torque_nm([0.1] * 5, q, v, 0.004)[0].tolist() == [0.1, 0.0, 0.1, 0.1, 0.1]
    tau, events = guard.torque_nm([0.1] * 5, np.array([0, np.nan, 0, 0, 0]), v, 0.005)
    assert tau.tolist() == [0.0] * 5 and "non-finite" in events[0]["reason"]


def test_estop_is_latched_and_every_change_is_one_event():
    stop = EStop("hand")
    assert stop.handle({"action": "reset"}, 0.0) is None  # nothing to reset
    event = stop.handle({"action": "stop", "source": "key", "reason": "x"}, 1.0)
    assert event == {"kind": "safety", "stamp_s": 1.0, "device": "hand", "action": "estop", "source": "key", "reason": "x"}
    assert stop.handle({"action": "stop"}, 1.5) is None and stop.latched and stop.stops == 1
    assert stop.handle({"action": "reset", "source": "operator"}, 2.0)["action"] == "reset" and not stop.latched
    with pytest.raises(ValueError, match="expected"):
        stop.handle({"action": "halt"}, 3.0)
    with pytest.raises(ValueError, match="expected"):
        stop.handle([1, 2], 3.0)
