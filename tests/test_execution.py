"""Executing a grasp: ruckig's motion within the SVH limits at every streamed command, and the
simulated hand (hand node in lockstep on a LocalBus) reaching the target."""

import numpy as np
import pytest

from hardware import svh
from hardware.clock import SimClock
from learning.errors import LearningError
from learning.execution import GraspExecutor, MotionLimits, plan_motion
from sim_backend.cli import GRASP_TARGET_RAD
from sim_backend.sim_hand import SimHand
from teleop.bus import codec, topics
from teleop.bus import LocalBus
from teleop.nodes.hand_node import HandNode

#: Finite-difference slack on the limits (ruckig's samples are exact; differences of 10 ms
#: samples of a jerk-limited profile are averages, so they stay within the limits).
TOL = 1e-6


def _limits_hold(q, period_s, lim: MotionLimits, q0):
    """Velocity, acceleration and jerk by finite differences of the streamed positions (n, 9)."""
    q = np.vstack([q0, q0, q0, q])  # at rest before the start
    v = np.diff(q, axis=0) / period_s
    a = np.diff(v, axis=0) / period_s
    j = np.diff(a, axis=0) / period_s
    for x, limit, what in ((v, lim.velocity_rad_s, "velocity"), (a, lim.acceleration_rad_s2, "acceleration"),
                           (j, lim.jerk_rad_s3, "jerk")):
        ratio = np.abs(x).max(axis=0) / np.asarray(limit)
        assert np.all(ratio <= 1.0 + TOL), f"{what} over its limit: {ratio}"
    return np.abs(v).max(axis=0) / np.asarray(lim.velocity_rad_s)


def test_the_hand_node_executes_a_streamed_motion_within_limits():
    clock, bus = SimClock(), LocalBus()
    hand = HandNode(SimHand(clock=clock), bus, clock)
    streamed = []
    bus.subscribe(topics.HAND_COMMANDS,
                  lambda key, data: streamed.append(codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, data))))
    executor = GraspExecutor(bus, clock)
    q0 = hand.driver.read().channel_position_rad
    target = GRASP_TARGET_RAD
    motion = executor.move_to(hand.driver.read(), target)
    per_command = int(round(motion.period_s / hand.period_s))
    settle_s = 1.0
    for k in range(int(round((motion.duration_s + settle_s) / hand.period_s))):
        if k % per_command == 0:
            executor.step()
        hand.step()
        clock.advance_s(hand.period_s)
    assert executor.done and executor.sent == len(motion.t_s) == len(streamed)
    q = np.array([s.position for s in streamed])
    assert all(s.names == svh.CHANNEL_FULL_NAMES for s in streamed)
    usage = _limits_hold(q, motion.period_s, MotionLimits(), q0)
    assert usage.max() > 0.95  # the slowest channel runs at its limit: time-optimal, not just slow
    np.testing.assert_allclose(q[-1], target, atol=1e-9)
    # the commands were applied by the same node that serves teleop, and the hand got there
    assert hand.counters()["commands_applied"] == len(streamed) and hand.counters()["commands_rejected"] == 0
    np.testing.assert_allclose(hand.driver.read().channel_position_rad, target, atol=0.02)
    # the duration is the slowest channel's: at least its distance over its velocity limit
    assert motion.duration_s >= np.max(np.abs(target - q0) / svh.MAX_VELOCITY_RAD_S)


def test_a_motion_from_a_moving_state_is_continuous_and_within_limits():
    rng = np.random.default_rng(2)
    lim = MotionLimits()
    for _ in range(20):
        q0 = rng.uniform(0.2, 0.8) * svh.CHANNEL_UPPER_RAD
        target = rng.uniform(0.0, 1.0, 9) * svh.CHANNEL_UPPER_RAD
        v0 = rng.uniform(-0.3, 0.3, 9) * svh.MAX_VELOCITY_RAD_S
        m = plan_motion(q0, target, v0_rad_s=v0)
        assert np.all(np.abs(m.v_rad_s) <= np.asarray(lim.velocity_rad_s) + 1e-9)
        assert np.all(np.abs(m.a_rad_s2) <= np.asarray(lim.acceleration_rad_s2) + 1e-9)
        np.testing.assert_allclose(m.q_rad[-1], target, atol=1e-9)
        np.testing.assert_allclose(m.v_rad_s[-1], 0.0, atol=1e-9)
        # the first sample continues the current motion (one period at ≈ v0)
        np.testing.assert_allclose(m.q_rad[0], q0 + v0 * m.period_s, atol=0.5 * lim.acceleration_rad_s2[0] * m.period_s**2 + 1e-9)


def test_run_streams_in_real_time_with_an_injected_wait():
    clock, bus = SimClock(), LocalBus()
    stamps = []
    bus.subscribe(topics.HAND_COMMANDS,
                  lambda key, data: stamps.append(codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, data)).stamp_s))
    executor = GraspExecutor(bus, clock)
    executor.start(plan_motion(np.zeros(9), 0.3 * svh.CHANNEL_UPPER_RAD))
    n = executor.run(lambda: clock.advance_s(0.01))
    assert n == executor.sent == len(stamps) > 10
    np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-9)  # one command per teleop period
    assert not executor.step()


def test_bad_input_is_a_clear_error():
    with pytest.raises(LearningError, match="outside the channel ranges"):
        plan_motion(np.zeros(9), np.full(9, 5.0))
    with pytest.raises(LearningError, match="expected 9"):
        plan_motion(np.zeros(8), np.zeros(9))
    with pytest.raises(LearningError, match="velocity_rad_s"):
        MotionLimits(velocity_rad_s=(0.0,) * 9)
