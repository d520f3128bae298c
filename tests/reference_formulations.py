"""The hot-path laws as they were before issue 15 made the shared 1 kHz loop cheap
(commit 37bde11), kept verbatim as references: ``tests/test_fast_paths.py`` runs them and the
optimised code on the same random inputs and asks for bit-identical results (1e-12 would do
for one call, but a lockstep session amplifies a last-bit difference into visible ones: a first-order
warm start of the closure's Newton, converged to the same 1e-13, moved a 6 s session's hand
currents by up to 0.9 A)."""

from __future__ import annotations

import math

import numpy as np

from hardware import uhex
from hardware.uhex_kinematics import FingerLinkage, UHexKinematics
from teleop.errors import TeleopConfigError
from teleop.passivity import DAMPING_CAP_OF_M, KAPPA_DECAY, KAPPA_MIN, P_TRACE_GROWTH, S_GRID, S_RISE, PassivityConfig
from teleop.safety import ExoGuard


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

    def actuator_jacobian(self, q14_rad) -> np.ndarray:
        self.torque_jacobians(q14_rad)
        return self._memo[2]

    def joint_torques(self, q14_rad, tau_actuator_nm) -> np.ndarray:
        return self.actuator_jacobian(q14_rad).T @ np.asarray(tau_actuator_nm, dtype=float).reshape(5)

    def actuator_angles(self, q14_rad) -> np.ndarray:
        q = self._q14(q14_rad)
        return np.array([fl.actuator_angle(q[self.joint_slices[f]]) for f, fl in zip(uhex.FINGERS, self.fingers)])


# --------------------------------------------------------------------------- passivity, vectorised over the ports
class PortObserver:
    """The exact passivity observer of ``n_ports`` zero-order-hold actuator ports.

    ``observe(q_rad)`` books the step that ended at this sample with the torque really held
    over it (``applied``); ``(n_ports,)`` attributes: ``energy_in_j``, ``energy_out_j``,
    ``energy_j = energy_in_j - energy_out_j``, ``velocity_rad_s`` (backward difference), and
    ``step_in_j`` the energy into the network over the last step. A non-finite position is
    refused (``TeleopConfigError``) and changes nothing: the pending step is then booked with
    the next valid position and the torque held before the gap, the one path that is not exact
    (an encoder fault; ``teleop.safety`` stops on it).
    """

    def __init__(self, n_ports: int) -> None:
        if int(n_ports) < 1:
            raise TeleopConfigError(f"passivity: n_ports must be >= 1, got {n_ports!r}")
        self.n_ports = int(n_ports)
        self.reset()

    def reset(self) -> None:
        """Restart: zero energies, no held torque, no previous position."""
        n = self.n_ports
        self.energy_in_j, self.energy_out_j, self.step_in_j = np.zeros(n), np.zeros(n), np.zeros(n)
        self.velocity_rad_s = np.zeros(n)
        self.tau_held_nm = np.zeros(n)
        self._q_last: np.ndarray | None = None

    @property
    def energy_j(self) -> np.ndarray:
        return self.energy_in_j - self.energy_out_j

    def vector(self, x, what: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float).reshape(-1)
        if arr.shape != (self.n_ports,) or not np.all(np.isfinite(arr)):
            raise TeleopConfigError(f"passivity: {what} must be {self.n_ports} finite numbers, got {x!r}")
        return arr

    def observe(self, q_rad, dt_s: float) -> np.ndarray:
        """Book the last step; returns the step's energy into the network (n_ports,) [J]."""
        q = self.vector(q_rad, "q [rad]")
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise TeleopConfigError(f"passivity: dt_s must be finite and > 0, got {dt_s!r}")
        dq = np.zeros(self.n_ports) if self._q_last is None else q - self._q_last
        e = -self.tau_held_nm * dq
        self.energy_in_j += np.maximum(e, 0.0)
        self.energy_out_j += np.maximum(-e, 0.0)
        self.step_in_j = e
        self.velocity_rad_s = dq / dt_s
        self._q_last = q
        return e

    def applied(self, tau_nm) -> None:
        """The torque the actuator really applies from now until the next sample [N m]."""
        self.tau_held_nm = self.vector(tau_nm, "applied torque [N m]")


class PortResponse:
    """The port's response identified online from the observer's own data (no configured
    model): an ARX model of the next encoder velocity (the mean over a step) fitted by
    recursive least squares with forgetting ``lam``::

        v(n+1) = theta . [v(n), v(n-1), tau(n), tau(n-1), tau(n-2)]

    It covers a mass (``I``: ``theta = [2, -1, k/2, 0, -k/2]``, ``k = dt / I``), a damper-like
    port (the operator's joint damping dominates: ``v(n+1) ~ tau(n) / b``) and mixtures.
    ``theta`` starts at the mass model of ``kappa0``. ``kappa = 2 theta[2]``, the response
    to this step's torque (``1 / M``), is never below ``kappa_floor = 1 / port_mass`` (a
    configured mass can only make it more cautious) nor ``KAPPA_MIN``, and may fall only
    slowly (``KAPPA_DECAY``): a poor fit while the port chatters may not make it look heavy.
    The covariance's trace is bounded by its initial one: without it a port at rest (no
    excitation) winds it up by ``1 / lam`` per step, 1e19 after 14 s, and the next motion
    throws ``theta`` to nonsense (measured: -5.8 mJ on a delayed wall held for 13 s)."""

    def __init__(self, n_ports: int, kappa_floor, kappa0: float, lam: float = 0.99) -> None:
        self.kappa_floor, self.lam = np.broadcast_to(np.asarray(kappa_floor, dtype=float), (n_ports,)), lam
        self.theta = np.tile([2.0, -1.0, 0.5 * kappa0, 0.0, -0.5 * kappa0], (n_ports, 1))
        self.p = np.tile(np.diag([1e-2, 1e-2, 1e2 * kappa0, 1e2 * kappa0, 1e2 * kappa0]), (n_ports, 1, 1))
        self.p_trace_max = P_TRACE_GROWTH * np.trace(self.p, axis1=1, axis2=2)
        self.phi = np.zeros((n_ports, 5))  # the regressor of the step being taken (tau(n) filled in later)
        self.kappa = np.maximum(np.full(n_ports, kappa0), self.kappa_floor)

    def update(self, v: np.ndarray, tau_held: np.ndarray) -> np.ndarray:
        """Feed ``v(n)`` and ``tau(n-1)``, the torque held over the last step; returns ``kappa``."""
        phi = self.phi
        phi[:, 2] = tau_held
        pphi = np.einsum("nij,nj->ni", self.p, phi)
        gain = pphi / (self.lam + np.einsum("ni,ni->n", phi, pphi))[:, None]
        self.theta = self.theta + gain * (v - np.einsum("ni,ni->n", phi, self.theta))[:, None]
        self.p = (self.p - gain[:, :, None] * pphi[:, None, :]) / self.lam
        trace = np.trace(self.p, axis1=1, axis2=2)
        wound = trace > self.p_trace_max  # no excitation (a port at rest): forgetting would blow P up
        if wound.any():
            self.p[wound] *= (self.p_trace_max[wound] / trace[wound])[:, None, None]
        relaxed = np.maximum(2.0 * self.theta[:, 2], self.kappa * KAPPA_DECAY)
        self.kappa = np.maximum(np.maximum(relaxed, KAPPA_MIN), self.kappa_floor)
        self.phi = np.stack([v, phi[:, 0], np.zeros_like(v), tau_held, phi[:, 3]], axis=1)
        return self.kappa

    def predicted_velocity(self, v: np.ndarray, tau_new: np.ndarray) -> np.ndarray:
        """``v(n+1)`` (n_ports, K) for candidate torques ``tau_new`` (n_ports, K)."""
        t, phi = self.theta, self.phi
        rest = t[:, 0] * phi[:, 0] + t[:, 1] * phi[:, 1] + t[:, 3] * phi[:, 3] + t[:, 4] * phi[:, 4]
        return rest[:, None] + 0.5 * self.kappa[:, None] * tau_new


class PassivityController:
    """One-port PO/PC on ``n_ports`` actuator ports (module docstring).

    ``filter(q_rad, f_nm, dt_s)`` observes, then returns the torque to apply; call
    ``applied(tau)`` when the actuator applied something else (driver clipping, a stale or
    refused command, an e-stop) and ``observe(q_rad)`` on cycles without a command. Attributes
    (n_ports,) after each call: ``energy_j`` (exact port energy), ``budget_j`` (what the
    controller may spend), ``alpha`` damping [N m s/rad], ``force_scale`` ``s``, ``reduced``
    (``s < 1``), ``saturated`` (the actuator limit cut command or damping), ``velocity_rad_s``,
    ``kappa`` the identified port response; ``forfeited_j`` the credit given up.
    """

    def __init__(self, dt_s: float, n_ports: int = 5, config: PassivityConfig | None = None) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise TeleopConfigError(f"PassivityController: dt_s must be finite and > 0, got {dt_s!r}")
        self.dt_s = float(dt_s)
        self.observer = PortObserver(n_ports)
        self.n_ports = self.observer.n_ports
        self.config = config or PassivityConfig()
        self.torque_limit_nm = self._per_port(self.config.torque_limit_nm, "torque_limit_nm")
        mass = self.config.port_mass_nm_s_rad
        self.port_mass = self._per_port(math.inf if mass is None else mass, "port_mass_nm_s_rad")
        self.reset()

    def reset(self) -> None:
        """Restart (a session start, a driver reconnect): energies zero, nothing held."""
        n = self.n_ports
        self.observer.reset()
        self.response = PortResponse(n, 1.0 / self.port_mass, 1.0 / self.config.initial_mass_nm_s_rad)
        self.forfeited_j = np.zeros(n)
        self.alpha, self.force_scale = np.zeros(n), np.ones(n)
        self.reduced, self.saturated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        self.steps = 0

    def _per_port(self, value, name: str) -> np.ndarray:
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.size not in (1, self.n_ports):
            raise TeleopConfigError(f"PassivityConfig.{name}: expected 1 or {self.n_ports} values, got {v.size}")
        return np.broadcast_to(v, (self.n_ports,)).copy()

    @property
    def energy_j(self) -> np.ndarray:
        return self.observer.energy_j

    @property
    def budget_j(self) -> np.ndarray:
        return self.observer.energy_j - self.forfeited_j

    @property
    def velocity_rad_s(self) -> np.ndarray:
        return self.observer.velocity_rad_s

    @property
    def kappa(self) -> np.ndarray:
        return self.response.kappa

    def observe(self, q_rad, dt_s: float | None = None) -> None:
        """Book the last step (on every cycle, used command or not); caps the credit."""
        obs = self.observer
        obs.observe(q_rad, self.dt_s if dt_s is None else float(dt_s))
        self.response.update(obs.velocity_rad_s, obs.tau_held_nm)
        np.maximum(self.forfeited_j, obs.energy_j - self.config.credit_limit_j, out=self.forfeited_j)

    def applied(self, tau_nm) -> None:
        """The torque really applied until the next sample (see ``PortObserver.applied``)."""
        self.observer.applied(tau_nm)

    def filter(self, q_rad, f_nm, dt_s: float | None = None) -> np.ndarray:
        """Torques to apply (n_ports,) [N m] from actuator angles ``q_rad`` and commanded
        torques ``f_nm`` (both (n_ports,)); books them as applied."""
        dt = self.dt_s if dt_s is None else float(dt_s)
        self.observe(q_rad, dt)  # the sample is booked even when the command is refused below
        f = self.observer.vector(f_nm, "f [N m]")
        return self.control(f, self.budget_j, dt)

    def control(self, f_nm: np.ndarray, budget_j: np.ndarray, dt_s: float) -> np.ndarray:
        """The PC on an already observed step with budget ``budget_j`` (n_ports,) [J]."""
        lim, v, cfg = self.torque_limit_nm, self.observer.velocity_rad_s, self.config
        tau1 = np.clip(f_nm, -lim, lim)
        alpha, s = np.zeros(self.n_ports), np.ones(self.n_ports)
        if cfg.enabled:
            # Hannaford & Ryu's damper on the deficit left with the command's passive part (its
            # active part is force reduction's), capped at DAMPING_CAP_OF_M * M
            e_pc = budget_j + dt_s * np.maximum(-tau1 * v, 0.0)
            need = (e_pc < 0.0) & (v * v > cfg.velocity_gate_rad_s**2)
            alpha[need] = -e_pc[need] / (dt_s * v[need] ** 2)
            alpha = np.minimum(alpha, DAMPING_CAP_OF_M / self.response.kappa)
            s = self._force_scale(tau1, alpha, v, budget_j, dt_s)
        tau_wanted = s * tau1 - alpha * v
        tau = np.clip(tau_wanted, -lim, lim)
        self.saturated = (np.abs(f_nm) > lim) | (tau != tau_wanted)
        self.alpha, self.force_scale, self.reduced = alpha, s, s < 1.0
        self.observer.applied(tau)
        self.steps += 1
        return tau

    def _force_scale(self, tau1, alpha, v, budget_j, dt_s) -> np.ndarray:
        """The largest ``s`` of ``S_GRID``, at most ``S_RISE`` above the last one (a cut is
        immediate, a recovery takes a few steps: no chatter between cut and full force), whose
        predicted step keeps the budget >= 0, ``W - dt tau(s) v_next(s) >= 0`` with
        ``tau(s) = clip(s tau1 - alpha v)`` as applied; where none does, the one predicting the
        most energy (``s = 0``: the damper only)."""
        lim = self.torque_limit_nm[:, None]
        tau_s = np.clip(S_GRID[None, :] * tau1[:, None] - (alpha * v)[:, None], -lim, lim)
        e_pred = budget_j[:, None] - dt_s * tau_s * self.response.predicted_velocity(v, tau_s)
        ok = (e_pred >= 0.0) & (S_GRID[None, :] <= self.force_scale[:, None] + S_RISE)
        last = S_GRID.size - 1
        best = np.where(ok.any(axis=1), last - np.argmax(ok[:, ::-1], axis=1), last - np.argmax(e_pred[:, ::-1], axis=1))
        return S_GRID[best]


# --------------------------------------------------------------------------- the exo's guard
class ReferenceExoGuard(ExoGuard):
    """``ExoGuard`` with its vectorised ``torque_nm``."""

    def torque_nm(self, requested_nm, q_rad, v_rad_s, stamp_s: float) -> tuple[np.ndarray, list[dict]]:
        q, v = np.asarray(q_rad, dtype=float), np.asarray(v_rad_s, dtype=float)
        events = []
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            event = self.estop.trigger(stamp_s, "exo", "non-finite encoder reading")
            events += [event] if event else []
        elif np.any(np.abs(v) > self.speed):
            axes = np.flatnonzero(np.abs(v) > self.speed).tolist()
            event = self.estop.trigger(stamp_s, "exo", f"actuators {axes} faster than the velocity limit")
            events += [event] if event else []
        if self.estop.latched:
            return np.zeros(uhex.N_ACTUATORS), events
        req = np.asarray(requested_nm, dtype=float)
        tau = np.clip(req, -self.torque, self.torque)
        outward = ((q > self.upper) & (tau > 0)) | ((q < self.lower) & (tau < 0))
        tau = np.where(outward, 0.0, tau)
        events += self._clip.update(np.abs(req) > self.torque, stamp_s) + self._range.update(outward, stamp_s)
        return tau, events
