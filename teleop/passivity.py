"""Time-domain passivity observer and controller (PO/PC) on the actuator ports, with no
configured model of the device, the operator or the remote side.

Methods, with the literature's names:

- **Passivity observer (PO)** and **passivity controller (PC)**, Hannaford & Ryu 2002
  ("Time-domain passivity control of haptic interfaces", IEEE T-RA 18(1)): the observer sums
  the energy flowing into the network; the controller is a variable damper
  ``alpha = -E / (dT v^2)`` that dissipates what the network generated.
- **Energy-bounded command** (force reduction, after the energy-bounding idea of Kim & Ryu
  2004, "Energy bounding algorithm based on passivity theorem for stable haptic interaction
  control"): where the command would let the port deliver more than it has stored, it is
  scaled down; a zero torque is lossless.
- **Bounded energy credit**, our remedy for the PO's known "energy credit delays action"
  (which Ryu, Preusche, Hannaford & Hirzinger 2005, "Time domain passivity control with
  reference energy following", IEEE T-CST 13(5), answer with a reference energy): what a port
  may spend later is capped at ``credit_limit_j``.
- **Bursts of damping** (the same paper's other concern): the damper only repairs a deficit
  and is capped at half the port's identified discrete mass; the force scale falls at once
  but rises at most ``S_RISE`` per step.
- **Port identification** (our choice): the one-step prediction the controller needs comes
  from an ARX model fitted online to the observer's own data (``PortResponse``); a configured
  port mass can only make it more cautious.
- The two-port, time-delay version for the exo <-> hand channel is ``teleop.passivity_twoport``.

Sign convention. ``tau`` is the torque the actuator applies to the operator and ``q`` the
actuator angle, both positive in flexion; everything behind the actuator is the network, which
absorbs ``-tau dq``. The actuator holds a torque over each step (zero-order hold), so from the
encoder angles the observer is *exact*::

    e(n)  = -tau_held (q(n) - q(n-1))            energy into the network over the last step [J]
    E_in += max(e, 0),  E_out += max(-e, 0),  E = E_in - E_out    (the port energy, >= 0: passive)

``tau_held`` is what the actuator really applied (``applied``), so a clipped, zeroed (stale
command, refused input, e-stop) or restarted output is booked as it was. The controller
decides the next torque with the budget ``W`` (``E`` with its credit capped; the two-port
gives its own), ``v = (q(n) - q(n-1)) / dt`` and the predicted next velocity ``v_hat(tau)``::

    tau1  = clip(f, +-tau_max)
    W'    = W + dt max(-tau1 v, 0)                      (the command's passive part counts)
    alpha = min(-W' / (dt v^2), M / 2)   if W' < 0 and |v| > v_gate, else 0      (Ryu's damper)
    s     = the largest s on S_GRID, <= s_prev + S_RISE, with
            W - dt tau(s) v_hat(tau(s)) >= 0,   tau(s) = clip(s tau1 - alpha v, +-tau_max)
            (none: the s predicting the most energy)
    tau   = tau(s)

Guarantee and its limit: the observer is exact at every sample and the controller never lets
the *predicted* step take ``W`` below zero, so the true port energy goes below zero only by a
prediction miss, which the next steps see and stop delivering on. How small that stays is
measured, not proven: ``tests/test_passivity_sweep.py`` (plant inertia and wall stiffness
0.25-4x, 0-100 ms delay, 0-20 % loss, plant at 10x the controller rate) and the lockstep
sessions (``docs/teleop.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from hardware.config import dataclass_kwargs
from teleop.calibration import read_toml_table
from teleop.errors import TeleopConfigError


@dataclass(frozen=True)
class PassivityConfig:
    """Passivity controller settings (every default is model-free).

    - ``torque_limit_nm``: actuator limit, scalar or per port (0.4 N m, the default of
      ``hardware.uhex_kinematics.UHexConfig.actuator_limit_nm``).
    - ``credit_limit_j``: the largest energy a port may store for later output (5 mJ; a huge value:
      Hannaford & Ryu's unbounded PO).
    - ``port_mass_nm_s_rad``: an optional model, the port's discrete mass ``M = I / dt``
      (``damping_cap_nm_s_rad``), scalar or per port (None: none, the default). It can
      only make the controller more cautious: the identified ``1 / M`` is never taken
      below ``1 / port_mass``.
    - ``initial_mass_nm_s_rad``: ``M`` assumed until the port's response is identified
      (0.005 N m s/rad, lighter than any U-HEx port: cautious).
    - ``velocity_gate_rad_s``: no damping below this speed (1e-3 rad/s).
    - ``enabled``: ``False`` leaves the command untouched (apart from the actuator limit)
      but still observes the energy.
    """

    torque_limit_nm: float | tuple[float, ...] = 0.4
    credit_limit_j: float = 5e-3
    port_mass_nm_s_rad: float | tuple[float, ...] | None = None
    initial_mass_nm_s_rad: float = 5e-3
    velocity_gate_rad_s: float = 1e-3
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("torque_limit_nm", "port_mass_nm_s_rad", "initial_mass_nm_s_rad"):
            if getattr(self, name) is None:
                continue
            values = np.atleast_1d(np.asarray(getattr(self, name), dtype=float))
            if values.ndim != 1 or np.any(~(values > 0)):
                raise TeleopConfigError(
                    f"PassivityConfig.{name}: expected values > 0 (scalar or per port), got {getattr(self, name)!r}"
                )
        if not self.credit_limit_j >= 0:
            raise TeleopConfigError(f"PassivityConfig.credit_limit_j: expected >= 0 J, got {self.credit_limit_j!r}")
        if not (math.isfinite(self.velocity_gate_rad_s) and self.velocity_gate_rad_s > 0):
            raise TeleopConfigError(
                f"PassivityConfig.velocity_gate_rad_s: expected a finite value > 0, got {self.velocity_gate_rad_s!r}"
            )

    @classmethod
    def from_dict(cls, data: dict) -> "PassivityConfig":
        return cls(**dataclass_kwargs(cls, data, error=TeleopConfigError))

    @classmethod
    def from_toml(cls, path) -> "PassivityConfig":
        """From the ``[passivity]`` table of a TOML file."""
        return cls.from_dict(read_toml_table(path, "passivity", "passivity"))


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
        arr = np.asarray(x, dtype=float).reshape(-1)  # (a finite sum: all finite, checked in µs)
        if arr.shape != (self.n_ports,) or not (math.isfinite(sum(arr.tolist())) or np.all(np.isfinite(arr))):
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
        self.step_in_j, self.velocity_rad_s, self._q_last = e, dq / dt_s, q
        return e

    def applied(self, tau_nm) -> None:
        """The torque the actuator really applies from now until the next sample [N m]."""
        self.tau_held_nm = self.vector(tau_nm, "applied torque [N m]")


#: force-reduction factors tried, 0 (damper only) to 1 (the full command), (33,)
S_GRID = np.linspace(0.0, 1.0, 33)
#: the same from 1 down to 0, as floats (the order ``_force_scale`` tries them in)
S_DOWN = S_GRID[::-1].copy()
#: how much the force scale may rise per step (0 to 1 in four steps)
S_RISE = 0.25
#: the smallest port response kept [rad/s per N m] (an infinitely heavy port is not believed)
KAPPA_MIN = 1e-3
#: how fast the identified response may fall per step (a time constant of 100 steps)
KAPPA_DECAY = 0.99
#: how far the identification's covariance may grow past its start (its trace); a port at rest
#: would wind it up by 1 / lam per step without bound
P_TRACE_GROWTH = 100.0
#: the deficit damper's cap as a fraction of the identified port mass M = 1 / kappa
DAMPING_CAP_OF_M = 0.5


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
        self.kappa_floor, self.lam = np.broadcast_to(np.asarray(kappa_floor, dtype=float), (n_ports,)).copy(), lam
        self.theta = np.tile([2.0, -1.0, 0.5 * kappa0, 0.0, -0.5 * kappa0], (n_ports, 1))
        self.p = np.tile(np.diag([1e-2, 1e-2, 1e2 * kappa0, 1e2 * kappa0, 1e2 * kappa0]), (n_ports, 1, 1))
        self.p_trace_max = P_TRACE_GROWTH * np.trace(self.p, axis1=1, axis2=2)
        self.phi = np.zeros((n_ports, 5))  # the regressor of the step being taken (tau(n) filled in later)
        self.kappa = np.maximum(np.full(n_ports, kappa0), self.kappa_floor)

    def update(self, v: np.ndarray, tau_held: np.ndarray) -> np.ndarray:
        """Feed ``v(n)`` and ``tau(n-1)``, the torque held over the last step; returns ``kappa``
        (compiled: ``theta += g (v - phi.theta)``, ``g = P phi / (lam + phi.P phi)``, ``P = (P - g (P phi)^T) / lam``)."""
        _rls_update(self.theta, self.p, self.phi, self.p_trace_max, self.kappa, self.kappa_floor,
                    np.asarray(v, dtype=float), np.asarray(tau_held, dtype=float), self.lam)
        return self.kappa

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
        """The PC on an already observed step with budget ``budget_j`` (n_ports,) [J] (compiled, port by port)."""
        n, r = self.n_ports, self.response
        tau, self.alpha, self.force_scale, self.saturated = np.empty(n), np.empty(n), self.force_scale.copy(), np.empty(n, bool)
        _control(self.config.enabled, self.config.velocity_gate_rad_s**2, float(dt_s), self.torque_limit_nm,
                 self.observer.velocity_rad_s, np.asarray(f_nm, dtype=float), np.asarray(budget_j, dtype=float),
                 r.kappa, r.theta, r.phi, tau, self.alpha, self.force_scale, self.saturated)
        self.reduced = self.force_scale < 1.0
        self.observer.applied(tau)
        self.steps += 1
        return tau


@numba.njit("void(f8[:, :], f8[:, :, :], f8[:, :], f8[:], f8[:], f8[:], f8[:], f8[:], f8)", cache=True, error_model="numpy")
def _rls_update(theta, p, phi, p_trace_max, kappa, kappa_floor, v, tau_held, lam):
    """``PortResponse.update`` in place, port by port."""
    pphi = np.empty(5)
    for i in range(theta.shape[0]):
        phi[i, 2] = tau_held[i]
        den, pred = 0.0, 0.0
        for a in range(5):
            pphi[a] = p[i, a, 0] * phi[i, 0] + p[i, a, 1] * phi[i, 1] + p[i, a, 2] * phi[i, 2] + \
                p[i, a, 3] * phi[i, 3] + p[i, a, 4] * phi[i, 4]
            den += phi[i, a] * pphi[a]
            pred += phi[i, a] * theta[i, a]
        err, trace = v[i] - pred, 0.0
        for a in range(5):
            g = pphi[a] / (lam + den)
            theta[i, a] += g * err
            for b in range(5):
                p[i, a, b] = (p[i, a, b] - g * pphi[b]) / lam
            trace += p[i, a, a]
        if trace > p_trace_max[i]:  # no excitation (a port at rest): forgetting would blow P up
            p[i] *= p_trace_max[i] / trace
        kappa[i] = max(max(max(2.0 * theta[i, 2], kappa[i] * KAPPA_DECAY), KAPPA_MIN), kappa_floor[i])  # relaxed
        phi[i, 4], phi[i, 3], phi[i, 1] = phi[i, 3], phi[i, 2], phi[i, 0]  # the next regressor, tau(n) to fill in
        phi[i, 0], phi[i, 2] = v[i], 0.0


@numba.njit("f8(f8, f8, f8, f8, f8, f8, f8, f8)", cache=True, error_model="numpy")
def _force_scale(tau1: float, alpha_v: float, lim: float, budget_j: float, dt_s: float, rest: float, half_kappa: float,
                 s_max: float) -> float:
    """The largest ``s`` of ``S_GRID``, at most ``s_max`` (``S_RISE`` above the last one: a cut
    is immediate, a recovery takes a few steps, no chatter between cut and full force), whose
    predicted step keeps the budget >= 0, ``W - dt tau(s) v_next(s) >= 0`` with
    ``tau(s) = clip(s tau1 - alpha v)`` as applied and ``v_next = rest + kappa tau / 2``
    (``PortResponse``); where none does, the one predicting the most energy (``s = 0``: the
    damper only). Searched from the top: most steps keep the full force."""
    best_s, best_e = 1.0, -math.inf
    for s in S_DOWN:
        tau = min(max(s * tau1 - alpha_v, -lim), lim)
        e = budget_j - dt_s * tau * (rest + half_kappa * tau)
        if e >= 0.0 and s <= s_max:
            return s
        if e > best_e:
            best_s, best_e = s, e
    return best_s


@numba.njit("void(b1, f8, f8, f8[:], f8[:], f8[:], f8[:], f8[:], f8[:, :], f8[:, :], f8[:], f8[:], f8[:], b1[:])",
            cache=True, error_model="numpy")
def _control(enabled, gate2, dt_s, limit, velocity, f_nm, budget_j, kappa, theta, phi, tau, alpha, scale, saturated):
    """``PassivityController.control``: writes ``tau``, ``alpha``, ``scale`` (in: the last one) and ``saturated``."""
    for i in range(tau.shape[0]):
        lim, v, f, w = limit[i], velocity[i], f_nm[i], budget_j[i]
        tau1, a, s = min(max(f, -lim), lim), 0.0, 1.0
        if enabled:
            # Hannaford & Ryu's damper on the deficit left with the command's passive part (its
            # active part is force reduction's), capped at DAMPING_CAP_OF_M * M
            e_pc = w + dt_s * max(-tau1 * v, 0.0)
            if e_pc < 0.0 and v * v > gate2:
                a = -e_pc / (dt_s * (v * v))
            a = min(a, DAMPING_CAP_OF_M / kappa[i])
            rest = theta[i, 0] * phi[i, 0] + theta[i, 1] * phi[i, 1] + theta[i, 3] * phi[i, 3] + theta[i, 4] * phi[i, 4]
            s = _force_scale(tau1, a * v, lim, w, dt_s, rest, 0.5 * kappa[i], scale[i] + S_RISE)
        tau_wanted = s * tau1 - a * v
        tau[i] = min(max(tau_wanted, -lim), lim)
        alpha[i], scale[i], saturated[i] = a, s, abs(f) > lim or tau[i] != tau_wanted


def damping_cap_nm_s_rad(jacobian, inertia_kg_m2, dt_s: float) -> float:
    """``M = 1 / sum_k j_k^2 dt / I_k`` [N m s/rad]: the discrete "mass" of an actuator port
    driving joints ``k`` of inertia ``I_k`` through ``tau_k = j_k tau_a`` (a 1-DoF port:
    ``I / dt``). A damper ``-alpha v(n)`` held over the step is unstable above ``2 M`` (the
    operator's own damping only raises that bound); ``M`` keeps a margin of 2."""
    j = np.asarray(jacobian, dtype=float).reshape(-1)
    inertia = np.broadcast_to(np.asarray(inertia_kg_m2, dtype=float).reshape(-1), j.shape)
    if not (math.isfinite(dt_s) and dt_s > 0) or np.any(~(inertia > 0)):
        raise TeleopConfigError(f"damping_cap_nm_s_rad: needs dt_s > 0 and inertias > 0, got {dt_s!r}, {inertia_kg_m2!r}")
    mobility = float(np.sum(j * j * dt_s / inertia))
    return math.inf if mobility == 0.0 else 1.0 / mobility
