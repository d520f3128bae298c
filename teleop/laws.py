"""The control laws of one operator as the teleop node uses them: the calibration-normalised
joint mapping with its target filter, force reflection (currents → channel torques → gains →
operator joint torques) and the null-space solver (14 desired joint torques → 5 actuator
torques)."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from teleop.calibration import Calibration
from teleop.force_reflection import ForceReflection, ForceReflectionConfig
from teleop.mapping import JointMapping, MappingConfig
from teleop.nullspace import NullSpaceConfig, NullSpaceSolver

log = logging.getLogger(__name__)


class TeleopLaws:
    """The control laws of one operator, as the node uses them.

    ``mapping`` (``teleop.mapping.JointMapping``, calibration-normalised, with its target
    filter), ``reflection`` (``teleop.force_reflection.ForceReflection``: currents →
    channel torques → gains → operator joint torques), ``solver``
    (``teleop.nullspace.NullSpaceSolver``: 14 desired joint torques → 5 actuator torques).
    """

    def __init__(self, mapping, reflection, solver) -> None:
        self.mapping, self.reflection, self.solver = mapping, reflection, solver
        self._mapped_key, self._mapped = None, None

    @classmethod
    def default(cls, calibration: Calibration | None = None, mapping: MappingConfig | None = None,
                reflection: ForceReflectionConfig | None = None, nullspace: NullSpaceConfig | None = None,
                feedback_gain: float = 1.0) -> "TeleopLaws":
        """The laws of these configs (defaults for None; no calibration: the nominal ranges,
        with a warning). ``feedback_gain`` scales every per-finger reflection gain (before
        the law's saturation)."""
        if calibration is None:
            log.warning("no operator calibration given: using nominal joint ranges")
            calibration = Calibration.nominal()
        joint_mapping = JointMapping(calibration, mapping or MappingConfig())
        rc = reflection or ForceReflectionConfig()
        rc = replace(rc, gain=tuple(g * feedback_gain for g in rc.gain))
        return cls(joint_mapping, ForceReflection(joint_mapping.jacobian(), rc), NullSpaceSolver(nullspace))

    def hand_command(self, q14_rad: np.ndarray, dt_s: float, key=None) -> np.ndarray:
        """Filtered channel targets (9,) [rad] for operator joints q14 (14,) [rad]. With a
        ``key`` (e.g. the exo sample's sequence number) the mapping of q14 is reused while
        the key stays the same; the filter steps on every call."""
        if key is None or key != self._mapped_key:
            self._mapped, self._mapped_key = self.mapping.map(q14_rad), key
        return self.mapping.smooth(self._mapped, dt_s).values

    def operator_torques(self, current_a: np.ndarray, q14_rad: np.ndarray) -> np.ndarray:
        """Desired operator joint torques (14,) [N m] from the hand's channel currents (9,) [A]."""
        return self.reflection.operator_torques(current_a)

    def solve(self, tau14_nm, q14_rad, jacobians):
        """``(tau_actuator_nm (5,), rendering_error_nm (5,))``."""
        return self.solver.solve(tau14_nm, q14_rad, jacobians)
