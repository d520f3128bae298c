"""Typed states and commands of the hand and the exoskeleton, SI units, with timestamps.

All arrays are float64 numpy arrays whose shapes are given per field; ``stamp_s`` is the
driver clock's time at which the values were sampled (or the command was applied).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hardware import svh, uhex
from hardware.errors import InvalidCommandError


@dataclass(frozen=True)
class HandState:
    """What the SVH reports.

    ``channel_*``: (9,) in ``svh.CHANNEL_NAMES`` order; ``joint_*``: (20,) in
    ``svh.JOINT_NAMES`` order. ``channel_torque_nm`` is the joint torque estimated from the
    motor current through the per-channel torque constant (see the driver's config).
    """

    stamp_s: float
    channel_position_rad: np.ndarray
    channel_velocity_rad_s: np.ndarray
    channel_current_a: np.ndarray
    channel_torque_nm: np.ndarray
    joint_position_rad: np.ndarray
    joint_velocity_rad_s: np.ndarray


@dataclass(frozen=True)
class HandCommand:
    """Position targets of the 9 channels [rad], (9,)."""

    channel_target_rad: np.ndarray
    stamp_s: float = 0.0


@dataclass(frozen=True)
class ExoState:
    """What the U-HEx reports: 14 operator joints and 5 actuators.

    ``joint_*``: (14,) in ``uhex.JOINT_NAMES`` order; ``motor_*``: (5,) in
    ``uhex.ACTUATOR_NAMES`` order; ``motor_torque_nm`` is the torque the actuator applies.
    """

    stamp_s: float
    joint_position_rad: np.ndarray
    joint_velocity_rad_s: np.ndarray
    motor_position_rad: np.ndarray
    motor_velocity_rad_s: np.ndarray
    motor_torque_nm: np.ndarray


@dataclass(frozen=True)
class ExoCommand:
    """Torques of the 5 actuators [N m], (5,)."""

    motor_torque_nm: np.ndarray
    stamp_s: float = 0.0


@dataclass(frozen=True)
class Applied:
    """What a driver really applied: the clipped values and which entries were clipped."""

    values: np.ndarray
    clipped: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    stamp_s: float = 0.0

    @property
    def any_clipped(self) -> bool:
        return any(np.asarray(self.clipped).ravel().tolist())


def all_finite(values) -> bool:
    """Every entry of ``values`` is finite. A finite sum says so in a microsecond (an inf or a
    NaN anywhere makes the sum inf or NaN), where numpy's check costs several on a few values
    (these run every cycle); only a sum that overflows is checked entry by entry."""
    a = np.asarray(values, dtype=float)
    return math.isfinite(sum(a.ravel().tolist())) or bool(np.isfinite(a).all())


def checked_vector(values, n: int, what: str) -> np.ndarray:
    """``values`` as a float64 (n,) array; raises ``InvalidCommandError`` for a wrong
    length, a non-numeric entry, NaN or infinity, saying what was expected and what came."""
    try:
        v = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise InvalidCommandError(f"{what}: expected {n} numbers, got {values!r} ({exc})") from None
    if v.shape != (n,):
        raise InvalidCommandError(f"{what}: expected {n} values, got {v.size}")
    if all_finite(v):
        return v
    bad = ~np.isfinite(v)
    if bad.any():
        raise InvalidCommandError(
            f"{what}: entries {np.flatnonzero(bad).tolist()} are NaN or infinite ({v[bad].tolist()}); "
            "send finite values"
        )
    return v


def clip_to_range(v: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> Applied:
    """Clip ``v`` into ``[lower, upper]`` and report which entries were clipped.

    Policy for out-of-range targets everywhere in exograsp: clip, apply, and report."""
    clipped_v = np.minimum(np.maximum(v, lower), upper)  # (np.clip's result at half its cost)
    return Applied(values=clipped_v, clipped=clipped_v != v)


def check_hand_targets(channel_target_rad) -> Applied:
    """Validate and clip 9 SVH channel targets [rad] (see ``checked_vector``)."""
    v = checked_vector(channel_target_rad, svh.N_CHANNELS, "SVH channel targets [rad]")
    return clip_to_range(v, svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)


def check_exo_torques(motor_torque_nm, limit_nm: np.ndarray) -> Applied:
    """Validate and clip 5 exoskeleton actuator torques [N m] to ``±limit_nm``."""
    v = checked_vector(motor_torque_nm, uhex.N_ACTUATORS, "U-HEx actuator torques [N m]")
    return clip_to_range(v, -np.asarray(limit_nm), np.asarray(limit_nm))
