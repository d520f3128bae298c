"""The hot-path laws as they were before issue 15 made the shared 1 kHz loop cheap
(commit 37bde11), kept verbatim as references: ``tests/test_fast_paths.py`` runs them and the
optimised code on the same random inputs and asks for equal results (to 1e-12 where
not bit-identical)."""

from __future__ import annotations

import math

import numpy as np

from hardware import uhex
from hardware.uhex_kinematics import FingerLinkage, UHexKinematics


# --------------------------------------------------------------------------- U-HEx closure
class ReferenceLinkage(FingerLinkage):
    """``FingerLinkage`` with the closure residual evaluated in full every Newton iteration."""

    def _residual(self, phi: float, psi: float, q1: float, q2: float):
        ax, ay, r, (p1x, p1y), (p2x, p2y), t1, h1, t2, h2, l1, link1_sq, link2_sq = self._consts
        bx, by = ax + r * math.cos(phi), ay + r * math.sin(phi)
        cs, sn = math.cos(psi), math.sin(psi)
        r1x, r1y = cs * p1x - sn * p1y, sn * p1x + cs * p1y
        r2x, r2y = cs * p2x - sn * p2y, sn * p2x + cs * p2y
        u1x, u1y, n1x, n1y = math.cos(q1), -math.sin(q1), math.sin(q1), math.cos(q1)
        a2 = q1 + q2
        u2x, u2y, n2x, n2y = math.cos(a2), -math.sin(a2), math.sin(a2), math.cos(a2)
        c1x, c1y = t1 * u1x + h1 * n1x, t1 * u1y + h1 * n1y
        c2x, c2y = l1 * u1x + t2 * u2x + h2 * n2x, l1 * u1y + t2 * u2y + h2 * n2y
        d1x, d1y = -t1 * n1x + h1 * u1x, -t1 * n1y + h1 * u1y  # dC1/dq1
        d22x, d22y = -t2 * n2x + h2 * u2x, -t2 * n2y + h2 * u2y  # dC2/dq2
        d21x, d21y = -l1 * n1x + d22x, -l1 * n1y + d22y  # dC2/dq1
        dbx, dby = -r * math.sin(phi), r * math.cos(phi)
        e1x, e1y = bx + r1x - c1x, by + r1y - c1y
        e2x, e2y = bx + r2x - c2x, by + r2y - c2y
        f = (e1x * e1x + e1y * e1y - link1_sq, e2x * e2x + e2y * e2y - link2_sq)
        fx = ((2 * (e1x * dbx + e1y * dby), 2 * (e1x * -r1y + e1y * r1x)),
              (2 * (e2x * dbx + e2y * dby), 2 * (e2x * -r2y + e2y * r2x)))
        fq = ((-2 * (e1x * d1x + e1y * d1y), 0.0), (-2 * (e2x * d21x + e2y * d21y), -2 * (e2x * d22x + e2y * d22y)))
        return f, fx, fq

    def _newton(self, phi: float, psi: float, q1: float, q2: float, rtol: float = 1e-13):
        tol1, tol2 = rtol * self.config.link1_m**2, rtol * self.config.link2_m**2
        for _ in range(40):
            f, fx, fq = self._residual(phi, psi, q1, q2)
            if abs(f[0]) < tol1 and abs(f[1]) < tol2:
                return phi, psi, fx, fq
            det = fx[0][0] * fx[1][1] - fx[0][1] * fx[1][0]
            if det == 0.0 or not math.isfinite(det):
                return None
            dphi = (fx[1][1] * f[0] - fx[0][1] * f[1]) / det
            dpsi = (-fx[1][0] * f[0] + fx[0][0] * f[1]) / det
            step = max(abs(dphi), abs(dpsi))
            if step > 0.3:  # damp large steps so Newton stays on the assembly branch
                dphi, dpsi = dphi * 0.3 / step, dpsi * 0.3 / step
            phi, psi = phi - dphi, psi - dpsi
        return None

    def torque_jacobian(self, q_rad) -> np.ndarray:
        _phi, _psi, fx, fq = self._solve2(*self._driven(q_rad))
        det = fx[0][0] * fx[1][1] - fx[0][1] * fx[1][0]
        dphi = [-(fx[1][1] * fq[0][k] - fx[0][1] * fq[1][k]) / det for k in range(2)]
        j = np.zeros(self.n_joints)
        j[self.driven_index[0]], j[self.driven_index[1]] = -dphi[0], -dphi[1]
        return j

    def actuator_angle(self, q_rad) -> float:
        return -(self._solve2(*self._driven(q_rad))[0] - self.crank0_rad)


class ReferenceKinematics(UHexKinematics):
    """``UHexKinematics`` over ``ReferenceLinkage``s, each finger's j made on its own."""

    def __init__(self, config=None) -> None:
        super().__init__(config)
        self.fingers = [ReferenceLinkage(self.config.fingers[f]) for f in uhex.FINGERS]

    def torque_jacobians(self, q14_rad) -> list[np.ndarray]:
        q = self._q14(q14_rad)
        key = q.tobytes()
        if self._memo is not None and self._memo[0] == key:
            return list(self._memo[1])
        jacs = [fl.torque_jacobian(q[self.joint_slices[f]]) for f, fl in zip(uhex.FINGERS, self.fingers)]
        for j in jacs:
            j.flags.writeable = False
        jac = np.zeros((uhex.N_ACTUATORS, uhex.N_JOINTS))
        for i, (f, j) in enumerate(zip(uhex.FINGERS, jacs)):
            jac[i, self.joint_slices[f]] = j
        jac.flags.writeable = False
        self._memo = (key, jacs, jac)
        return list(jacs)

    def actuator_angles(self, q14_rad) -> np.ndarray:
        q = self._q14(q14_rad)
        return np.array([fl.actuator_angle(q[self.joint_slices[f]]) for f, fl in zip(uhex.FINGERS, self.fingers)])
