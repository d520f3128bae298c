"""U-HEx kinematics: one planar, underactuated linkage per finger and its torque Jacobian.

No public kinematic parameters of the U-HEx exist, so each finger module is modelled as a
documented, configurable planar mechanism in the finger's flexion plane (see
``docs/exoskeleton.md``; dimensions in ``hardware.uhex_config``). Frame: origin on the MCP axis, x distal along the metacarpal,
y dorsal; flexion rotates the phalanges clockwise (towards -y).

Per finger (2-DoF flexion chain, e.g. MCP q1 and PIP q2)::

    A (actuator, fixed on the hand back) --crank r--> B
    B carries a rigid coupler with points D1, D2 (local offsets p1, p2)
    D1 --link c1--> C1 (contact, proximal phalanx: t1 along it, h1 dorsal)
    D2 --link c2--> C2 (contact, middle phalanx: t2 along it, h2 dorsal)

Unknowns x = (phi, psi) (crank and coupler angles), closure
F(x, q) = [|D1 - C1|^2 - c1^2, |D2 - C2|^2 - c2^2] = 0, solved by Newton from the nearest
node of a grid computed at construction by continuation from the assembly mode at q = 0.
Mobility is 2: with the actuator free the exo follows both joints; with it locked one
DoF remains (underactuation), so one torque reaches both joints through two contacts.

Actuator angle theta = -(phi - phi_0) (zero with the finger extended, growing with
flexion). Virtual work, tau_a d(theta) = tau_j . dq, gives

    tau_joints_nm = j(q) * tau_actuator_nm,   j = d(theta)/dq = -(dphi/dq),
    dx/dq = -F_x^{-1} F_q     (implicit function theorem).

Entries of j for joints the linkage does not drive (abduction, thumb CMC) are zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from hardware import uhex
from hardware.errors import KinematicsConfigError, KinematicsError, LinkageClosureError
from hardware.uhex import HUMAN_JOINT_RANGE_DEG, HUMAN_LOWER_RAD, HUMAN_UPPER_RAD
from hardware.uhex_config import FingerLinkageConfig, UHexConfig, default_finger_configs

__all__ = [  # the configs, ranges and errors live in hardware.uhex_config/uhex/errors; re-exported here
    "HUMAN_JOINT_RANGE_DEG", "HUMAN_LOWER_RAD", "HUMAN_UPPER_RAD", "FingerLinkage", "FingerLinkageConfig",
    "KinematicsConfigError", "KinematicsError", "LinkageClosureError", "LinkagePose", "UHexConfig",
    "UHexKinematics", "default_finger_configs",
]


@numba.njit("Tuple((b1, f8, f8, f8, f8, f8, f8, f8, f8, f8))(f8[:], f8, f8, f8, f8, f8)", cache=True)
def _closure_newton(k, phi, psi, q1, q2, rtol):
    """Newton on the closure of one linkage (``FingerLinkage._newton``), in scalars: the terms
    of q (contacts C1, C2 and their derivatives) once per solve, F_q only at the solution
    (``tests/reference_formulations.py`` evaluates all of them every iteration; the results are
    bit-identical). ``k``: the linkage's constants (``FingerLinkage._consts_a``). Returns
    (converged, phi, psi, F_x (4 values, row-major), F_q[0][0], F_q[1][0], F_q[1][1])."""
    ax, ay, r, p1x, p1y, p2x, p2y, t1, h1, t2, h2, l1, link1_sq, link2_sq = (
        k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8], k[9], k[10], k[11], k[12], k[13])
    tol1, tol2 = rtol * link1_sq, rtol * link2_sq
    u1x, u1y, n1x, n1y = math.cos(q1), -math.sin(q1), math.sin(q1), math.cos(q1)
    a2 = q1 + q2
    u2x, u2y, n2x, n2y = math.cos(a2), -math.sin(a2), math.sin(a2), math.cos(a2)
    c1x, c1y = t1 * u1x + h1 * n1x, t1 * u1y + h1 * n1y
    c2x, c2y = l1 * u1x + t2 * u2x + h2 * n2x, l1 * u1y + t2 * u2y + h2 * n2y
    for _ in range(40):
        cp, sp, cs, sn = math.cos(phi), math.sin(phi), math.cos(psi), math.sin(psi)
        bx, by = ax + r * cp, ay + r * sp
        r1x, r1y = cs * p1x - sn * p1y, sn * p1x + cs * p1y
        r2x, r2y = cs * p2x - sn * p2y, sn * p2x + cs * p2y
        dbx, dby = -r * sp, r * cp
        e1x, e1y = bx + r1x - c1x, by + r1y - c1y
        e2x, e2y = bx + r2x - c2x, by + r2y - c2y
        f0, f1 = e1x * e1x + e1y * e1y - link1_sq, e2x * e2x + e2y * e2y - link2_sq
        a, b = 2 * (e1x * dbx + e1y * dby), 2 * (e1x * -r1y + e1y * r1x)
        c, d = 2 * (e2x * dbx + e2y * dby), 2 * (e2x * -r2y + e2y * r2x)
        if abs(f0) < tol1 and abs(f1) < tol2:
            d1x, d1y = -t1 * n1x + h1 * u1x, -t1 * n1y + h1 * u1y  # dC1/dq1
            d22x, d22y = -t2 * n2x + h2 * u2x, -t2 * n2y + h2 * u2y  # dC2/dq2
            d21x, d21y = -l1 * n1x + d22x, -l1 * n1y + d22y  # dC2/dq1
            return (True, phi, psi, a, b, c, d, -2 * (e1x * d1x + e1y * d1y), -2 * (e2x * d21x + e2y * d21y),
                    -2 * (e2x * d22x + e2y * d22y))
        det = a * d - b * c
        if det == 0.0 or not math.isfinite(det):
            break
        dphi = (d * f0 - b * f1) / det
        dpsi = (-c * f0 + a * f1) / det
        step = max(abs(dphi), abs(dpsi))
        if step > 0.3:  # damp large steps so Newton stays on the assembly branch
            dphi, dpsi = dphi * 0.3 / step, dpsi * 0.3 / step
        phi, psi = phi - dphi, psi - dpsi
    return False, phi, psi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


@numba.njit("i8(f8[:, :], f8[:, :, :, :], f8[:, :], f8[:, :], f8[:], f8[:], i8[:, :], f8[:, :], f8[:, :], f8[:])", cache=True)
def _solve_fingers(consts, grid, lo, span, crank0, q14, driven, last, jac, theta):
    """Every finger's closure at the joints ``q14`` (14,), as ``FingerLinkage._solve2`` does
    finger by finger: the last solution if its joints did not move, Newton from it if they
    moved < 0.02 rad, else from the nearest ``grid`` node. ``last`` (5, 7) keeps per finger
    (q1, q2, phi, psi, j1, j2, valid) between calls; fills the (5, 14) ``jac`` (its two driven
    entries ``j = -(first row of -F_x^-1 F_q)``) and the angles ``theta = -(phi - crank0)``.
    Returns the first finger whose closure fails, or -1."""
    n = grid.shape[1] - 1
    for i in range(consts.shape[0]):
        q1, q2 = q14[driven[i, 0]], q14[driven[i, 1]]
        row = last[i]
        if not (row[6] == 1.0 and row[0] == q1 and row[1] == q2):
            ok = False
            if row[6] == 1.0 and abs(row[0] - q1) < 0.02 and abs(row[1] - q2) < 0.02:
                ok, phi, psi, a, b, c, d, f0, f1, f2 = _closure_newton(consts[i], row[2], row[3], q1, q2, 1e-13)
            if not ok:
                gi = int(round(min(max((q1 - lo[i, 0]) / span[i, 0], 0.0), 1.0) * n))
                gk = int(round(min(max((q2 - lo[i, 1]) / span[i, 1], 0.0), 1.0) * n))
                ok, phi, psi, a, b, c, d, f0, f1, f2 = _closure_newton(consts[i], grid[i, gi, gk, 0], grid[i, gi, gk, 1],
                                                                       q1, q2, 1e-13)
                if not ok:
                    row[6] = 0.0
                    return i
            det = a * d - b * c
            row[0], row[1], row[2], row[3], row[6] = q1, q2, phi, psi, 1.0
            row[4], row[5] = (d * f0 - b * f1) / det, (d * 0.0 - b * f2) / det
        jac[i, driven[i, 0]], jac[i, driven[i, 1]] = row[4], row[5]
        theta[i] = -(row[2] - crank0[i])
    return -1


@dataclass(frozen=True)
class LinkagePose:
    """Solved linkage: angles [rad] and points [m] (each (2,)) in the finger-plane frame."""

    crank_rad: float
    coupler_rad: float
    points_m: dict[str, np.ndarray]


class FingerLinkage:
    """One finger's linkage: closure, actuator angle and torque Jacobian.

    ``q_rad``: (n_joints,) the finger's sensed joints in ``uhex.FINGER_JOINTS`` order."""

    GRID = 12  # grid cells per joint axis for the warm starts

    def __init__(self, config: FingerLinkageConfig | None = None) -> None:
        self.config = cfg = config or FingerLinkageConfig()
        if cfg.finger not in uhex.FINGERS:
            raise KinematicsConfigError(f"unknown finger {cfg.finger!r}; valid: {', '.join(uhex.FINGERS)}")
        names = uhex.FINGER_JOINTS[cfg.finger]
        self.n_joints = len(names)
        self.driven_index = tuple(names.index(j) for j in cfg.driven_joints)
        lengths = dict(crank_m=cfg.crank_m, link1_m=cfg.link1_m, link2_m=cfg.link2_m,
                       proximal_length_m=cfg.proximal_length_m, middle_length_m=cfg.middle_length_m)
        bad = {k: v for k, v in lengths.items() if not v > 0}
        if bad:
            raise LinkageClosureError(f"{cfg.finger} linkage: lengths must be positive, got {bad}")
        self._consts = (float(cfg.base_m[0]), float(cfg.base_m[1]), cfg.crank_m, tuple(cfg.coupler_p1_m),
                        tuple(cfg.coupler_p2_m), *cfg.contact1_m, *cfg.contact2_m, cfg.proximal_length_m,
                        cfg.link1_m**2, cfg.link2_m**2)
        self._consts_a = np.array([*self._consts[:3], *self._consts[3], *self._consts[4], *self._consts[5:]])
        self._lo = np.radians([cfg.q1_range_deg[0], cfg.q2_range_deg[0]])
        self._hi = np.radians([cfg.q1_range_deg[1], cfg.q2_range_deg[1]])
        self._last: tuple | None = None  # (q1, q2, (phi, psi, F_x, F_q)) of the last solve
        self._grid = self._build_grid()
        self.crank0_rad = self._solve2(0.0, 0.0)[0]

    # --- closure -------------------------------------------------------------------------
    def _newton(self, phi: float, psi: float, q1: float, q2: float, rtol: float = 1e-13):
        """Damped Newton on F(x, q) = 0 from (phi, psi): (phi, psi, F_x, F_q) at the
        solution (the derivatives for the Jacobian come free), None if it does not converge
        (``_closure_newton``, compiled: a 1 kHz loop solves each finger once or twice per cycle)."""
        ok, phi, psi, a, b, c, d, fq0, fq1, fq2 = _closure_newton(self._consts_a, phi, psi, q1, q2, rtol)
        return ((phi, psi, ((a, b), (c, d)), ((fq0, 0.0), (fq1, fq2))) if ok else None)

    def _fail(self, q1: float, q2: float, why: str) -> LinkageClosureError:
        c = self.config
        return LinkageClosureError(
            f"{c.finger} linkage does not close at MCP={math.degrees(q1):.1f} deg, "
            f"PIP={math.degrees(q2):.1f} deg ({why}); crank_m={c.crank_m}, link1_m={c.link1_m}, "
            f"link2_m={c.link2_m}, coupler p1={c.coupler_p1_m}, p2={c.coupler_p2_m}: fix the "
            "dimensions (links long enough to reach both contacts) or narrow q1/q2_range_deg"
        )

    def _check_conditioning(self, fx, q1, q2) -> None:
        det = fx[0][0] * fx[1][1] - fx[0][1] * fx[1][0]
        scale = math.hypot(*fx[0]) * math.hypot(*fx[1])
        if abs(det) < 1e-3 * scale:
            raise self._fail(q1, q2, f"near-singular closure, |det| / scale = {abs(det) / scale:.1e}")

    def _build_grid(self) -> np.ndarray:
        """(GRID+1, GRID+1, 2) solutions on the q grid, by continuation from q = 0."""
        c, n = self.config, self.GRID
        sol = self._newton(math.radians(c.crank0_deg), math.radians(c.coupler0_deg), 0.0, 0.0)
        if sol is None:
            raise self._fail(0.0, 0.0, "no assembly near crank0_deg/coupler0_deg")
        q1s = np.linspace(self._lo[0], self._hi[0], n + 1)
        q2s = np.linspace(self._lo[1], self._hi[1], n + 1)
        grid = np.zeros((n + 1, n + 1, 2))
        sub = 8  # continuation sub-steps between nodes

        def walk(start, qa, qb):
            x = start
            for s in np.linspace(0.0, 1.0, sub + 1)[1:]:
                q = qa + s * (qb - qa)
                y = self._newton(x[0], x[1], q[0], q[1])
                if y is None:
                    raise self._fail(q[0], q[1], "no solution continuing from the neighbouring pose")
                if max(abs(y[0] - x[0]), abs(y[1] - x[1])) > 0.2:
                    raise self._fail(q[0], q[1], "the assembly jumps to another branch (fold point)")
                self._check_conditioning(y[2], q[0], q[1])
                x = y[:2]
            return x

        # from q = 0 to the first column node (lo, lo), then rows and columns
        x = walk(sol, np.zeros(2), np.array([q1s[0], q2s[0]]))
        for i, q1 in enumerate(q1s):
            if i > 0:
                x = walk(tuple(grid[i - 1, 0]), np.array([q1s[i - 1], q2s[0]]), np.array([q1, q2s[0]]))
            grid[i, 0] = x
            y = x
            for k in range(1, n + 1):
                y = walk(y, np.array([q1, q2s[k - 1]]), np.array([q1, q2s[k]]))
                grid[i, k] = y
        return grid

    def _solve2(self, q1: float, q2: float) -> tuple[float, float, tuple, tuple]:
        """(phi, psi, F_x, F_q) at (q1, q2): the last solution if q is unchanged, Newton
        from it if q moved less than 0.02 rad (a 1 kHz loop), else from the nearest grid node."""
        last = self._last
        if last is not None and last[0] == q1 and last[1] == q2:
            return last[2]
        x = None
        if last is not None and abs(last[0] - q1) < 0.02 and abs(last[1] - q2) < 0.02:
            x = self._newton(last[2][0], last[2][1], q1, q2)
        if x is None:
            x = self._solve_from_grid(q1, q2)
        self._last = (q1, q2, x)
        return x

    def _solve_from_grid(self, q1: float, q2: float) -> tuple[float, float, tuple, tuple]:
        n = self.GRID
        span = self._hi - self._lo
        i = int(round(min(max((q1 - self._lo[0]) / span[0], 0.0), 1.0) * n))
        k = int(round(min(max((q2 - self._lo[1]) / span[1], 0.0), 1.0) * n))
        x = self._newton(self._grid[i, k, 0], self._grid[i, k, 1], q1, q2)
        if x is None:
            raise self._fail(q1, q2, "outside the validated range or singular")
        return x

    def _driven(self, q_rad) -> tuple[float, float]:
        q = np.asarray(q_rad, dtype=float).reshape(-1)
        if q.shape != (self.n_joints,):
            raise KinematicsError(f"{self.config.finger}: expected {self.n_joints} joint angles, got {q.size}")
        return float(q[self.driven_index[0]]), float(q[self.driven_index[1]])

    # --- public --------------------------------------------------------------------------
    def solve(self, q_rad) -> LinkagePose:
        """The assembled linkage at ``q_rad`` (n_joints,)."""
        q1, q2 = self._driven(q_rad)
        phi, psi, _fx, _fq = self._solve2(q1, q2)
        c = self.config
        a = np.array(c.base_m)
        b = a + c.crank_m * np.array([math.cos(phi), math.sin(phi)])
        rot = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
        u1, n1 = np.array([math.cos(q1), -math.sin(q1)]), np.array([math.sin(q1), math.cos(q1)])
        u2 = np.array([math.cos(q1 + q2), -math.sin(q1 + q2)])
        n2 = np.array([math.sin(q1 + q2), math.cos(q1 + q2)])
        pip = c.proximal_length_m * u1
        pts = {
            "A": a, "B": b, "D1": b + rot @ c.coupler_p1_m, "D2": b + rot @ c.coupler_p2_m,
            "MCP": np.zeros(2), "PIP": pip, "tip": pip + c.middle_length_m * u2,
            "C1": c.contact1_m[0] * u1 + c.contact1_m[1] * n1,
            "C2": pip + c.contact2_m[0] * u2 + c.contact2_m[1] * n2,
        }
        return LinkagePose(phi, psi, pts)

    def closure_residual_m(self, q_rad) -> np.ndarray:
        """(2,) |D1C1| - link1_m, |D2C2| - link2_m at the solved pose [m]."""
        p = self.solve(q_rad).points_m
        return np.array([np.linalg.norm(p["D1"] - p["C1"]) - self.config.link1_m,
                         np.linalg.norm(p["D2"] - p["C2"]) - self.config.link2_m])

    def actuator_angle(self, q_rad) -> float:
        """theta = -(phi - phi_0) [rad]: 0 with the finger extended, positive in flexion."""
        return -(self._solve2(*self._driven(q_rad))[0] - self.crank0_rad)

    def contact_forces_n(self, q_rad, tau_actuator_nm: float) -> np.ndarray:
        """(2,) tensions [N] of the links D1C1, D2C2 (> 0: the link pulls the contact pin
        towards the exoskeleton) balancing ``tau_actuator_nm`` (massless, frictionless links).

        Statics with u_i = (C_i - D_i)/|C_i - D_i| and forces f_i u_i on the coupler at D_i:
        coupler moments about B, (D1-B) x f1 u1 + (D2-B) x f2 u2 = 0; crank moments about A,
        -tau_a + (B-A) x (f1 u1 + f2 u2) = 0 (the actuator turns the crank by -theta)."""
        p = self.solve(q_rad).points_m
        cross = lambda a, b: a[0] * b[1] - a[1] * b[0]  # noqa: E731
        u = [(p[c] - p[d]) / np.linalg.norm(p[c] - p[d]) for d, c in (("D1", "C1"), ("D2", "C2"))]
        m = np.array([[cross(p["D1"] - p["B"], u[0]), cross(p["D2"] - p["B"], u[1])],
                      [cross(p["B"] - p["A"], u[0]), cross(p["B"] - p["A"], u[1])]])
        return np.linalg.solve(m, np.array([0.0, float(tau_actuator_nm)]))

    def torque_jacobian(self, q_rad) -> np.ndarray:
        """j (n_joints,) with tau_joints_nm = j * tau_actuator_nm; j = d(theta)/dq."""
        j = np.zeros(self.n_joints)
        j[self.driven_index[0]], j[self.driven_index[1]] = self._dtheta_dq(*self._driven(q_rad))
        return j

    def _dtheta_dq(self, q1: float, q2: float) -> tuple[float, float]:
        """The two driven entries of j: -(first row of -F_x^{-1} F_q), the negated dphi/dq."""
        _phi, _psi, fx, fq = self._solve2(q1, q2)
        det = fx[0][0] * fx[1][1] - fx[0][1] * fx[1][0]
        return (fx[1][1] * fq[0][0] - fx[0][1] * fq[1][0]) / det, (fx[1][1] * fq[0][1] - fx[0][1] * fq[1][1]) / det


class UHexKinematics:
    """The five finger linkages of the U-HEx over the 14-vector in ``uhex.JOINT_NAMES`` order."""

    def __init__(self, config: UHexConfig | None = None) -> None:
        self.config = config or UHexConfig()
        missing = set(uhex.FINGERS) - set(self.config.fingers)
        if missing:
            raise KinematicsConfigError(f"missing finger linkages {sorted(missing)}")
        self.fingers = [FingerLinkage(self.config.fingers[f]) for f in uhex.FINGERS]
        self.joint_slices: dict[str, slice] = dict(uhex.FINGER_SLICES)
        self.actuator_limit_nm = np.array(self.config.actuator_limit_nm, dtype=float)
        self._memo: tuple | None = None  # (q14 bytes, per-finger j, (5, 14) J, (5,) theta) of the last pose
        #: per finger, the indices in the 14-vector of its two driven joints
        self._driven14 = np.array([(s.start + fl.driven_index[0], s.start + fl.driven_index[1])
                                   for fl, s in zip(self.fingers, (self.joint_slices[f] for f in uhex.FINGERS))])
        fl = self.fingers  # the fingers' constants, grids and ranges for ``_solve_fingers``
        self._consts = np.array([f._consts_a for f in fl])
        self._grids = np.array([f._grid for f in fl])
        self._lo, self._span = np.array([f._lo for f in fl]), np.array([f._hi - f._lo for f in fl])
        self._crank0 = np.array([f.crank0_rad for f in fl])
        self._last = np.zeros((uhex.N_ACTUATORS, 7))  # no solution yet

    def _q14(self, q14_rad) -> np.ndarray:
        q = np.asarray(q14_rad, dtype=float).reshape(-1)
        if q.shape != (uhex.N_JOINTS,):
            raise KinematicsError(f"expected {uhex.N_JOINTS} joint angles (uhex.JOINT_NAMES), got {q.size}")
        return q

    def _pose(self, q14_rad) -> tuple:
        """(key, per-finger j, J, theta) at ``q14_rad``, kept for the last pose: asking again at
        the same pose (a 1 kHz loop between two samples, or a read and a step of the simulator)
        costs a comparison. Every finger is solved in one compiled call (``_solve_fingers``)."""
        q = self._q14(q14_rad)
        key = q.tobytes()
        if self._memo is not None and self._memo[0] == key:
            return self._memo
        jac, theta = np.zeros((uhex.N_ACTUATORS, uhex.N_JOINTS)), np.empty(uhex.N_ACTUATORS)
        failed = _solve_fingers(self._consts, self._grids, self._lo, self._span, self._crank0, q, self._driven14,
                                self._last, jac, theta)
        if failed >= 0:
            a, b = self._driven14[failed]
            raise self.fingers[failed]._fail(float(q[a]), float(q[b]), "outside the validated range or singular")
        jac.flags.writeable = theta.flags.writeable = False  # shared by the callers at this pose
        self._memo = (key, [jac[i, self.joint_slices[f]] for i, f in enumerate(uhex.FINGERS)], jac, theta)
        return self._memo

    def torque_jacobians(self, q14_rad) -> list[np.ndarray]:
        """Per finger (``uhex.FINGERS`` order) j (n_joints,): tau_joints = j * tau_actuator (read-only
        rows of the (5, 14) J; kept for the last pose, ``_pose``)."""
        return list(self._pose(q14_rad)[1])

    def actuator_jacobian(self, q14_rad) -> np.ndarray:
        """(5, 14) J with theta_dot = J q_dot and tau_joints (14,) = J^T tau_actuator (5,) (read-only)."""
        return self._pose(q14_rad)[2]

    def actuator_angles(self, q14_rad) -> np.ndarray:
        """(5,) actuator angles theta [rad] at the operator's joints q14 [rad]."""
        return self._pose(q14_rad)[3].copy()

    def joint_torques(self, q14_rad, tau_actuator_nm) -> np.ndarray:
        """(14,) joint torques [N m] produced by the 5 actuator torques [N m]."""
        return self.actuator_jacobian(q14_rad).T @ np.asarray(tau_actuator_nm, dtype=float).reshape(5)
