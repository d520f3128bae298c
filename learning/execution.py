"""Executing a grasp: a jerk-limited joint-space motion streamed as hand commands.

``plan_motion`` asks ruckig for the time-optimal motion of the 9 channels from the current
state (position, velocity, acceleration) to a target at rest, every channel within its
velocity, acceleration and jerk limits (``hardware.svh.MAX_*``), all channels arriving
together, sampled every ``period_s`` (the teleop rate, 100 Hz). ``GraspExecutor`` streams
those samples on ``exograsp/hand/commands`` as the same CDR ``sensor_msgs/JointState`` the
teleop node sends (positions [rad], channel names, the plan's velocities), one per call of
``step()``: the hand node that serves teleoperation executes the learned grasp unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from hardware import svh
from hardware.types import check_hand_targets
from learning.errors import LearningError
from teleop.bus import codec, topics


@dataclass(frozen=True)
class MotionLimits:
    """Per-channel limits (9,) in ``svh.CHANNEL_NAMES`` order: [rad/s], [rad/s²], [rad/s³]."""

    velocity_rad_s: tuple[float, ...] = tuple(svh.MAX_VELOCITY_RAD_S)
    acceleration_rad_s2: tuple[float, ...] = tuple(svh.MAX_ACCELERATION_RAD_S2)
    jerk_rad_s3: tuple[float, ...] = tuple(svh.MAX_JERK_RAD_S3)

    def __post_init__(self) -> None:
        for name in ("velocity_rad_s", "acceleration_rad_s2", "jerk_rad_s3"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (svh.N_CHANNELS,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise LearningError(f"MotionLimits.{name} needs {svh.N_CHANNELS} finite values > 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class Motion:
    """Samples every ``period_s`` [s]: ``t_s`` (n,), ``q_rad``, ``v_rad_s``, ``a_rad_s2`` (n, 9);
    the first sample is one period after the start, the last is the target at rest."""

    period_s: float
    t_s: np.ndarray
    q_rad: np.ndarray
    v_rad_s: np.ndarray
    a_rad_s2: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if self.t_s.size else 0.0


def plan_motion(q0_rad, target_rad, v0_rad_s=None, a0_rad_s2=None, limits: MotionLimits | None = None,
                period_s: float = 1.0 / topics.COMMAND_RATE_HZ) -> Motion:
    """Ruckig's time-optimal, synchronised, jerk-limited motion from ``q0`` (9,) [rad] (with
    ``v0``, ``a0``, default 0) to ``target_rad`` (9,) at rest; targets outside the channel
    ranges are an error (clip them first: a plan must not rely on the driver's clipping)."""
    if not 0.0 < period_s <= 0.1:
        raise LearningError(f"period_s must be in (0, 0.1] s, got {period_s}")
    lim = limits or MotionLimits()
    q0 = _vector(q0_rad, "q0_rad")
    target = _vector(target_rad, "target_rad")
    applied = check_hand_targets(target)
    if applied.any_clipped:
        raise LearningError(f"target outside the channel ranges on {[svh.CHANNEL_NAMES[i] for i in np.flatnonzero(applied.clipped)]}: "
                            f"{target}; limits [0, {svh.CHANNEL_UPPER_RAD}]")
    otg, inp, out = Ruckig(svh.N_CHANNELS, period_s), InputParameter(svh.N_CHANNELS), OutputParameter(svh.N_CHANNELS)
    inp.current_position = q0.tolist()
    inp.current_velocity = (np.zeros(9) if v0_rad_s is None else _vector(v0_rad_s, "v0_rad_s")).tolist()
    inp.current_acceleration = (np.zeros(9) if a0_rad_s2 is None else _vector(a0_rad_s2, "a0_rad_s2")).tolist()
    inp.target_position = target.tolist()
    inp.max_velocity = list(lim.velocity_rad_s)
    inp.max_acceleration = list(lim.acceleration_rad_s2)
    inp.max_jerk = list(lim.jerk_rad_s3)
    q, v, a = [], [], []
    result = Result.Working
    while result == Result.Working:
        result = otg.update(inp, out)
        if result not in (Result.Working, Result.Finished):
            raise LearningError(f"ruckig could not plan the motion ({result}) from {q0} to {target}")
        q.append(out.new_position), v.append(out.new_velocity), a.append(out.new_acceleration)
        out.pass_to_input(inp)
    n = len(q)
    return Motion(period_s, period_s * np.arange(1, n + 1), np.array(q), np.array(v), np.array(a))


class GraspExecutor:
    """Streams a ``Motion`` on ``HAND_COMMANDS``: ``start(motion)``, then ``step()`` once per
    ``motion.period_s`` until it returns False. ``sent`` counts the commands put on the bus."""

    def __init__(self, bus, clock) -> None:
        self.clock = clock
        self._pub = bus.publisher(topics.HAND_COMMANDS)
        self._motion: Motion | None = None
        self._k = 0
        self.sent = 0

    def move_to(self, state, target_rad, limits: MotionLimits | None = None) -> Motion:
        """Plan from a ``HandState`` (its channel positions and velocities) to ``target_rad``
        (9,) [rad] at the teleop rate and start streaming it; returns the motion."""
        motion = plan_motion(state.channel_position_rad, target_rad, v0_rad_s=state.channel_velocity_rad_s,
                             limits=limits)
        self.start(motion)
        return motion

    def run(self, wait) -> int:
        """Stream the whole motion in real time: ``step()``, then ``wait()`` (e.g. a
        ``teleop.rate.RateLimiter(100, clock).sleep``), until done; returns commands sent."""
        n = 0
        while self.step():
            n += 1
            wait()
        return n

    def start(self, motion: Motion) -> None:
        if motion.q_rad.shape[1:] != (svh.N_CHANNELS,) or not np.all(np.isfinite(motion.q_rad)):
            raise LearningError(f"a motion needs finite (n, {svh.N_CHANNELS}) positions, got {motion.q_rad.shape}")
        self._motion, self._k = motion, 0

    @property
    def done(self) -> bool:
        return self._motion is None or self._k >= len(self._motion.t_s)

    def step(self) -> bool:
        """Publish the next sample (stamped with the clock); False once the motion is over."""
        if self.done:
            return False
        m, k = self._motion, self._k
        msg = codec.joint_state(svh.CHANNEL_FULL_NAMES, m.q_rad[k], m.v_rad_s[k], stamp_s=self.clock.now_s())
        self._pub.put(codec.encode(codec.JOINT_STATE, msg))
        self._k += 1
        self.sent += 1
        return True


def _vector(x, what: str) -> np.ndarray:
    v = np.asarray(x, dtype=float).reshape(-1)
    if v.shape != (svh.N_CHANNELS,) or not np.all(np.isfinite(v)):
        raise LearningError(f"{what}: expected {svh.N_CHANNELS} finite channel values "
                            f"({', '.join(svh.CHANNEL_NAMES)}), got shape {np.shape(x)}")
    return v
