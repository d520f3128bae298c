"""Underactuation: the actuator torques that best render desired operator joint torques.

After Sarac et al. 2018 (rendering strategies for underactuated hand exoskeletons). Each
finger ``i`` has ``n_i`` sensed joints but one actuator; its linkage maps the actuator
torque to joint torques through the torque Jacobian ``j_i(q)`` (contract C,
``hardware.uhex_kinematics``)::

    tau_joints_i = j_i(q) * tau_a,i                    j_i (n_i,), tau_a,i scalar [N m]

so only torques in ``range(j_i)`` can be rendered. Per finger, with ``W_i`` the diagonal
joint weights and ``lam`` a small effort weight::

    tau_a,i = argmin_{|t| <= L_i}  (j_i t - tau_d,i)^T W_i (j_i t - tau_d,i) + lam t^2
            = clip( j_i^T W_i tau_d,i / (j_i^T W_i j_i + lam), -L_i, +L_i )

The closed form is exact: the problem is a 1-D convex quadratic, whose box-constrained
minimiser is the clipped unconstrained one; the five fingers decouple because the whole
hand's Jacobian (14, 5) is block diagonal and ``W`` diagonal (the test checks the
closed form against the same problem as a 5-variable QP solved by daqp). The desired
torque splits into a renderable part and a null-space part, W-orthogonal to ``j_i``::

    tau_d = P tau_d + (I - P) tau_d,      P = j (j^T W j)^-1 j^T W

The null-space part (e.g. any abduction torque, a PIP/MCP ratio the linkage cannot
produce) is what no actuator torque can render: it is reported, with the saturation
loss, as the rendering error ``||tau_d,i - j_i tau_a,i||_2`` [N m]. With one actuator
per finger there is no actuator redundancy, so the secondary objective only acts where
the primary one is indifferent: ``lam`` picks the least effort (``tau_a -> 0``) when
``j_i ~ 0`` (a singular linkage pose), and ``W`` says which joints' torques matter most
(e.g. a larger PIP weight favours the fingertip contact over the MCP torque).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware import all_finite, uhex
from hardware.config import dataclass_kwargs
from teleop.calibration import read_toml_table
from teleop.errors import TeleopConfigError

#: Slices of each finger's joints into the 14-vector (``hardware.uhex.FINGER_SLICES``).
FINGER_SLICES: dict[str, slice] = uhex.FINGER_SLICES
#: First joint of each finger in the 14-vector, and the finger (actuator) of each joint.
_STARTS = np.array([FINGER_SLICES[f].start for f in uhex.FINGERS])
_FINGER_OF_JOINT = np.repeat(np.arange(uhex.N_ACTUATORS), [len(uhex.FINGER_JOINTS[f]) for f in uhex.FINGERS])


@dataclass(frozen=True)
class NullSpaceConfig:
    """Rendering settings.

    - ``joint_weights``: ``W`` diagonal (14,), default 1 (plain least squares in N m).
    - ``effort_weight``: ``lam``, default 1e-6 (dimensionless next to ``j^T W j`` ~ 1).
    - ``actuator_limit_nm``: ``L`` (5,), default 0.4 N m (``UHexConfig`` default).
    """

    joint_weights: tuple[float, ...] = (1.0,) * uhex.N_JOINTS
    effort_weight: float = 1e-6
    actuator_limit_nm: tuple[float, ...] = (0.4,) * uhex.N_ACTUATORS

    def __post_init__(self) -> None:
        for name, n in (("joint_weights", uhex.N_JOINTS), ("actuator_limit_nm", uhex.N_ACTUATORS)):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise TeleopConfigError(f"NullSpaceConfig.{name}: expected {n} finite values >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (math.isfinite(self.effort_weight) and self.effort_weight >= 0):
            raise TeleopConfigError(f"NullSpaceConfig.effort_weight: expected a finite value >= 0, got {self.effort_weight!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "NullSpaceConfig":
        return cls(**dataclass_kwargs(cls, data, what="[nullspace]", error=TeleopConfigError))

    @classmethod
    def from_toml(cls, path) -> "NullSpaceConfig":
        """From the ``[nullspace]`` table of a TOML file."""
        return cls.from_dict(read_toml_table(path, "nullspace", "null-space"))


@dataclass(frozen=True)
class RenderingResult:
    """``tau_actuator_nm`` (5,), ``rendering_error_nm`` (5,), ``tau_rendered_nm`` (14,)
    = j tau_a, ``tau_null_nm`` (14,) the unrenderable part (I - P) tau_d, ``saturated`` (5,)."""

    tau_actuator_nm: np.ndarray
    rendering_error_nm: np.ndarray
    tau_rendered_nm: np.ndarray
    tau_null_nm: np.ndarray
    saturated: np.ndarray


class NullSpaceSolver:
    """Desired operator joint torques (14,) → actuator torques (5,) (module docstring).

    ``kinematics``: optional object with ``torque_jacobians(q14) -> list of (n_i,)``
    (``hardware.uhex_kinematics.UHexKinematics``), used when ``solve`` gets no Jacobians.
    """

    def __init__(self, config: NullSpaceConfig | None = None, kinematics=None) -> None:
        self.config = config or NullSpaceConfig()
        self.kinematics = kinematics
        self._w = np.asarray(self.config.joint_weights)
        self._limit = np.asarray(self.config.actuator_limit_nm)

    def _jacobians(self, q14_rad, jacobians) -> list[np.ndarray]:
        if jacobians is None:
            if self.kinematics is None:
                raise TeleopConfigError("NullSpaceSolver.solve: pass the Jacobians or construct the solver with kinematics")
            jacobians = self.kinematics.torque_jacobians(q14_rad)
        if len(jacobians) != uhex.N_ACTUATORS:
            raise TeleopConfigError(f"NullSpaceSolver: expected {uhex.N_ACTUATORS} Jacobians (uhex.FINGERS order), got {len(jacobians)}")
        out = []
        for finger, jac in zip(uhex.FINGERS, jacobians):
            j = np.asarray(jac, dtype=float).reshape(-1)
            n = len(uhex.FINGER_JOINTS[finger])
            if j.shape != (n,) or not all_finite(j):
                raise TeleopConfigError(f"NullSpaceSolver: the {finger} Jacobian must be {n} finite numbers, got {jac!r}")
            out.append(j)
        return out

    def solve_detailed(self, tau_desired_14, q14_rad=None, jacobians=None) -> RenderingResult:
        tau_d = np.asarray(tau_desired_14, dtype=float).reshape(-1)
        if tau_d.shape != (uhex.N_JOINTS,) or not all_finite(tau_d):
            raise TeleopConfigError(f"NullSpaceSolver: expected {uhex.N_JOINTS} finite desired joint torques [N m], got {tau_desired_14!r}")
        j = np.concatenate(self._jacobians(q14_rad, jacobians))  # (14,): the block diagonal's blocks
        w = self._w
        # per finger (the fingers' slices are contiguous, in FINGERS order): j^T W j, j^T W tau_d
        jwj, jwt = np.add.reduceat(w * j * j, _STARTS), np.add.reduceat(w * j * tau_d, _STARTS)
        denom = jwj + self.config.effort_weight
        t = np.divide(jwt, denom, out=np.zeros(uhex.N_ACTUATORS), where=denom > 0)
        tau_a = np.clip(t, -self._limit, self._limit)
        rendered = j * tau_a[_FINGER_OF_JOINT]
        ratio = np.divide(jwt, jwj, out=np.zeros(uhex.N_ACTUATORS), where=jwj > 0)
        null = tau_d - j * ratio[_FINGER_OF_JOINT]  # (jwj = 0: j = 0 there, null = tau_d)
        err = np.sqrt(np.add.reduceat((tau_d - rendered) ** 2, _STARTS))
        return RenderingResult(tau_a, err, rendered, null, tau_a != t)

    def solve(self, tau_desired_14, q14_rad=None, jacobians=None) -> tuple[np.ndarray, np.ndarray]:
        """``(tau_actuator_nm (5,), rendering_error_nm (5,))`` for desired joint torques
        (14,) [N m] at ``q14_rad`` (14,), with per-finger ``jacobians`` (list of 5)."""
        r = self.solve_detailed(tau_desired_14, q14_rad, jacobians)
        return r.tau_actuator_nm, r.rendering_error_nm
