"""Published facts of the Schunk SVH five-finger hand (right hand), in SI units.

The single source of the SVH's names, ranges, couplings and current limits for every
package: the simulated hand, the serial driver, the teleop mapping and the recorder all
read them from here. Source: ``shared/reference/hardware_facts.md``.

Channels (9, protocol order) drive 20 revolute joints: 9 actuated ("master") joints
plus 11 mimic joints with ``q_mimic = multiplier * q_master`` (offset 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PREFIX = "Right_Hand_"

CHANNEL_NAMES: tuple[str, ...] = (
    "Thumb_Flexion",
    "Thumb_Opposition",
    "Index_Finger_Distal",
    "Index_Finger_Proximal",
    "Middle_Finger_Distal",
    "Middle_Finger_Proximal",
    "Ring_Finger",
    "Pinky",
    "Finger_Spread",
)
N_CHANNELS = len(CHANNEL_NAMES)

#: Upper limit of each channel's master joint [rad]; every lower limit is 0.
CHANNEL_UPPER_RAD = np.array(
    [0.9704, 0.9879, 1.334, 0.79849, 1.334, 0.79849, 0.98175, 0.98175, 0.5829]
)
CHANNEL_LOWER_RAD = np.zeros(N_CHANNELS)

#: Current limits of firmware 2.3 [A] (symmetric, ±).
CURRENT_LIMIT_A = np.array([0.605, 0.605, 0.360, 0.688, 0.360, 0.350, 0.360, 0.360, 0.500])

#: Estimated joint torque per motor current [N m/A] per channel (gear included):
#: fingertip force per current ≈ 0.005–0.015 N/mA (the vendor's effort estimate) times the
#: finger's lever arm. The simulated hand uses these; a real hand needs calibrating
#: (``teleop.force_reflection.fit_current_torque``).
TORQUE_CONSTANT_NM_PER_A = np.array([1.0, 0.8, 0.35, 0.9, 0.35, 0.9, 0.9, 0.9, 0.4])

#: Encoder scale [rad/tick] per channel (sign included).
RAD_PER_TICK = np.array(
    [-5.706e-6, -6.828e-6, -2.956e-5, 2.0e-5, -2.956e-5, 2.0e-5, -2.178e-5, -2.178e-5, -1.289e-5]
)


@dataclass(frozen=True)
class Mimic:
    """A mimic joint: ``q[joint] = multiplier * q[master]``."""

    joint: str
    master: str
    multiplier: float


#: The 11 mimic couplings (joint names without prefix).
MIMICS: tuple[Mimic, ...] = (
    Mimic("j3", "Thumb_Flexion", 1.01511),
    Mimic("j4", "Thumb_Flexion", 1.44889),
    Mimic("j5", "Thumb_Opposition", 1.0),
    Mimic("j14", "Index_Finger_Distal", 1.0450),
    Mimic("j15", "Middle_Finger_Distal", 1.0454),
    Mimic("j12", "Ring_Finger", 1.3588),
    Mimic("j16", "Ring_Finger", 1.42093),
    Mimic("j13", "Pinky", 1.3588),
    Mimic("j17", "Pinky", 1.42307),
    Mimic("index_spread", "Finger_Spread", 0.5),
    Mimic("ring_spread", "Finger_Spread", 0.5),
)

#: All 20 joints (without prefix): the 9 masters in channel order, then the 11 mimics.
JOINT_NAMES: tuple[str, ...] = CHANNEL_NAMES + tuple(m.joint for m in MIMICS)
N_JOINTS = len(JOINT_NAMES)


def full_name(name: str) -> str:
    """``'Pinky'`` → ``'Right_Hand_Pinky'``."""
    return PREFIX + name


CHANNEL_FULL_NAMES = tuple(full_name(n) for n in CHANNEL_NAMES)
JOINT_FULL_NAMES = tuple(full_name(n) for n in JOINT_NAMES)


def coupling_matrix() -> np.ndarray:
    """Matrix ``A`` (20, 9) with ``q_joints = A @ q_channels``, rows in ``JOINT_NAMES`` order."""
    a = np.zeros((N_JOINTS, N_CHANNELS))
    a[:N_CHANNELS, :N_CHANNELS] = np.eye(N_CHANNELS)
    for row, m in enumerate(MIMICS, start=N_CHANNELS):
        a[row, CHANNEL_NAMES.index(m.master)] = m.multiplier
    return a


def joint_positions_from_channels(q_channels_rad: np.ndarray) -> np.ndarray:
    """Joint angles (20,) [rad] from channel angles (9,) [rad], couplings applied."""
    return coupling_matrix() @ np.asarray(q_channels_rad, dtype=float)


def joint_upper_rad() -> np.ndarray:
    """Upper limit of every joint (20,) [rad]: a mimic's is multiplier × master's."""
    return coupling_matrix() @ CHANNEL_UPPER_RAD


#: Largest position step of each channel's position controller (``dwmx`` [ticks/s], the
#: vendor driver's defaults; ``shared/reference/svh_protocol.md`` §5), read here as ticks per
#: second with the 1 ms time base (*unverified* reading: it gives 0.3–1.3 rad/s, a full stroke
#: in about 1–3 s).
POSITION_STEP_TICKS_PER_S = np.array([65000, 50000, 45000, 40000, 45000, 40000, 45000, 45000, 25000], dtype=float)

#: Channel velocity limit [rad/s]: ``dwmx × |rad/tick|``.
MAX_VELOCITY_RAD_S = POSITION_STEP_TICKS_PER_S * np.abs(RAD_PER_TICK)

#: Channel acceleration [rad/s²] and jerk [rad/s³] limits for planned motions. No published
#: value: our choice (*unverified*), full speed in 0.1 s and full acceleration in 0.05 s.
MAX_ACCELERATION_RAD_S2 = MAX_VELOCITY_RAD_S / 0.1
MAX_JERK_RAD_S3 = MAX_ACCELERATION_RAD_S2 / 0.05
