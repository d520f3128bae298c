"""Force reflection: SVH motor currents → hand joint torques → desired operator joint torques.

Per channel ``c`` (9, ``svh.CHANNEL_NAMES`` order), a linear current-torque model with a
soft deadband for the friction currents of a moving, unloaded finger::

    tau_c = s_c * k_c * dz(I_c - I0_c),    dz(x) = sign(x) * max(|x| - d_c, 0)      [N m]

(``k`` torque constant incl. gear [N m/A], ``I0`` zero-torque current [A], ``s = ±1``;
``fit_current_torque`` estimates them from (current, known torque) pairs).

The operator feels the reaction, mapped back through the joint mapping's Jacobian
``J = d q_svh / d q14`` (9, 14, ``JointMapping.jacobian()``), power-consistent for the
direct channels (the corresponding joint, scaled by the ratio of ranges), scaled by a
small gain per finger and saturated::

    tau_op = clip(-G (J^T tau), -tau_max, +tau_max)        (14,) [N m], + = flexion

so a hand that presses on an object while closing (``tau > 0``) makes the exoskeleton
resist the operator's closing (``tau_op < 0``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hardware import all_finite, svh, uhex
from hardware.config import dataclass_kwargs
from teleop.calibration import read_toml_table
from teleop.errors import CalibrationError, TeleopConfigError

#: Joint torque per motor current [N m/A] per channel: the SVH estimate
#: (``hardware.svh.TORQUE_CONSTANT_NM_PER_A``), which the simulated hand uses too. Calibrate per hand.
DEFAULT_TORQUE_CONSTANT_NM_PER_A = tuple(float(k) for k in svh.TORQUE_CONSTANT_NM_PER_A)

_PER_CHANNEL = ("torque_constant_nm_per_a", "zero_current_a", "sign", "deadband_a")


@dataclass(frozen=True)
class ForceReflectionConfig:
    """Force reflection settings (per-channel tuples in ``svh.CHANNEL_NAMES`` order).

    - ``torque_constant_nm_per_a``: ``k`` (defaults above), ``zero_current_a``: ``I0``
      (0), ``sign``: ``s`` (+1: positive current flexes).
    - ``deadband_a``: friction current ignored (default 0.05 A, about 10 % of the limits).
    - ``gain``: reflection gain per finger (``uhex.FINGERS`` order), default 0.3: small,
      as the paper recommends for stability.
    - ``max_operator_torque_nm``: saturation per operator joint (default 0.3 N m, below
      the 0.4 N m actuator limit).
    """

    torque_constant_nm_per_a: tuple[float, ...] = DEFAULT_TORQUE_CONSTANT_NM_PER_A
    zero_current_a: tuple[float, ...] = (0.0,) * svh.N_CHANNELS
    sign: tuple[float, ...] = (1.0,) * svh.N_CHANNELS
    deadband_a: tuple[float, ...] = (0.05,) * svh.N_CHANNELS
    gain: tuple[float, ...] = (0.3,) * uhex.N_ACTUATORS
    max_operator_torque_nm: float = 0.3

    def __post_init__(self) -> None:
        for name in _PER_CHANNEL + ("gain",):
            n = uhex.N_ACTUATORS if name == "gain" else svh.N_CHANNELS
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise TeleopConfigError(f"ForceReflectionConfig.{name}: expected {n} finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if any(s not in (-1.0, 1.0) for s in self.sign):
            raise TeleopConfigError(f"ForceReflectionConfig.sign: every entry must be +1 or -1, got {self.sign}")
        if any(x < 0 for x in self.torque_constant_nm_per_a + self.deadband_a + self.gain):
            raise TeleopConfigError("ForceReflectionConfig: torque constants, deadbands and gains must be >= 0")
        if not self.max_operator_torque_nm > 0:
            raise TeleopConfigError(f"ForceReflectionConfig.max_operator_torque_nm: expected > 0, got {self.max_operator_torque_nm!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "ForceReflectionConfig":
        return cls(**dataclass_kwargs(cls, data, what="[force_reflection]", error=TeleopConfigError))

    @classmethod
    def from_toml(cls, path: str | Path) -> "ForceReflectionConfig":
        """From the ``[force_reflection]`` table of a TOML file."""
        return cls.from_dict(read_toml_table(path, "force_reflection", "force reflection"))


@dataclass(frozen=True)
class ChannelFit:
    """``tau = sign * k * (I - I0)`` fitted on one channel; ``rms_nm`` the residual."""

    torque_constant_nm_per_a: float
    zero_current_a: float
    sign: float
    rms_nm: float


def fit_current_torque(current_a, torque_nm) -> ChannelFit:
    """Least squares ``tau = a I + b`` on (N,) pairs, then ``k = |a|``, ``s = sign(a)``,
    ``I0 = -b / a``. Use samples beyond the friction deadband (loaded finger)."""
    i = np.asarray(current_a, dtype=float).reshape(-1)
    t = np.asarray(torque_nm, dtype=float).reshape(-1)
    if i.shape != t.shape or i.size < 2 or not (np.all(np.isfinite(i)) and np.all(np.isfinite(t))):
        raise CalibrationError(f"fit_current_torque: expected two equally long finite series (>= 2), got {i.size} and {t.size}")
    if np.ptp(i) < 1e-6:
        raise CalibrationError("fit_current_torque: the currents do not vary; load the finger with several known torques")
    (a, b), *_ = np.linalg.lstsq(np.column_stack([i, np.ones_like(i)]), t, rcond=None)
    if abs(a) < 1e-9:
        raise CalibrationError("fit_current_torque: torque does not depend on the current (slope ~ 0); check the data pairing")
    rms = float(np.sqrt(np.mean((a * i + b - t) ** 2)))
    return ChannelFit(abs(float(a)), float(-b / a), float(np.sign(a)), rms)


class ForceReflection:
    """Currents → hand torques → operator torques (see module docstring).

    ``jacobian``: ``d q_svh / d q14`` (9, 14), normally ``JointMapping.jacobian()``.
    ``last_saturated`` (14,) bool: which operator torques hit ``max_operator_torque_nm``.
    """

    def __init__(self, jacobian, config: ForceReflectionConfig | None = None) -> None:
        self.config = c = config or ForceReflectionConfig()
        jac = np.asarray(jacobian, dtype=float)
        if jac.shape != (svh.N_CHANNELS, uhex.N_JOINTS) or not np.all(np.isfinite(jac)):
            raise TeleopConfigError(f"ForceReflection: jacobian must be finite ({svh.N_CHANNELS}, {uhex.N_JOINTS}), got shape {jac.shape}")
        self.jacobian = jac
        self._k = np.asarray(c.sign) * np.asarray(c.torque_constant_nm_per_a)
        self._i0 = np.asarray(c.zero_current_a)
        self._db = np.asarray(c.deadband_a)
        finger_of_joint = [uhex.FINGERS.index(n.split("_")[0]) for n in uhex.JOINT_NAMES]
        self.joint_gain = np.asarray(c.gain)[finger_of_joint]  # (14,)
        self.last_saturated = np.zeros(uhex.N_JOINTS, dtype=bool)

    def joint_torques(self, current_a) -> np.ndarray:
        """Hand joint torques (9,) [N m] from the channel currents (9,) [A]."""
        i = np.asarray(current_a, dtype=float).reshape(-1)
        if i.shape != (svh.N_CHANNELS,) or not all_finite(i):
            raise TeleopConfigError(f"ForceReflection: expected {svh.N_CHANNELS} finite currents [A], got {current_a!r}")
        x = i - self._i0
        return self._k * np.sign(x) * np.maximum(np.abs(x) - self._db, 0.0)

    def reflect(self, tau_channel_nm) -> np.ndarray:
        """Desired operator joint torques (14,) [N m] from hand joint torques (9,) [N m]."""
        tau = np.asarray(tau_channel_nm, dtype=float).reshape(-1)
        if tau.shape != (svh.N_CHANNELS,) or not all_finite(tau):
            raise TeleopConfigError(f"ForceReflection: expected {svh.N_CHANNELS} finite torques [N m], got {tau_channel_nm!r}")
        raw = -self.joint_gain * (self.jacobian.T @ tau)
        lim = self.config.max_operator_torque_nm
        out = np.clip(raw, -lim, lim)
        self.last_saturated = out != raw
        return out

    def operator_torques(self, current_a) -> np.ndarray:
        """Desired operator joint torques (14,) [N m] from the channel currents (9,) [A]."""
        return self.reflect(self.joint_torques(current_a))
