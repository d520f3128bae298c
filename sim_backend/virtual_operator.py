"""A virtual human operator: 14 finger joints under impedance, following a posture program.

Dynamics per joint (semi-implicit Euler, impedance implicit, stable at 1 kHz)::

    I qdd = K (q_ref - q) - B qd + tau_ext + tau_limit
    qd' = (I qd / dt + K (q_ref - q) + tau_ext + tau_limit) / (I / dt + B + K dt),  q' = q + dt qd'

``tau_ext`` (14,) [N m] is what the exoskeleton applies to the joints; ``tau_limit`` a stiff
spring outside the human range. The intention ``q_ref`` follows the program, phase by phase:
``approach`` (to the grasp's pre-shape), ``close`` (towards the grasp posture plus an
overshoot: the operator squeezes through the object), ``hold`` (reference frozen where the
grasp became firm), ``release`` (back to the pre-shape), ``rest``; ``done`` at the end.
Firm: ``min_fingers`` fingers feel max |tau_ext| >= ``firm_torque_nm`` while slower than
``stall_velocity_rad_s``, continuously for ``firm_dwell_s`` -> event ``stable_grasp`` (with
``require_force = false``: the posture reached and the hand settled for the dwell). No firm
grasp within ``timeout_s`` -> outcome ``no_grasp`` (+ ``discard`` or ``redo`` event). Open
configurations are held without force: ``stable_grasp`` once the hand has stayed slower
than ``settle_velocity_rad_s`` for ``firm_dwell_s`` (outcome ``not_settled`` if it has not
within ``timeout_s``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hardware import all_finite, uhex
from hardware.config import dataclass_kwargs, read_toml_table
from hardware.uhex import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD
from sim_backend.errors import SimExoError
from sim_backend.postures.loader import Posture, PostureLibrary, Program, StepSpec, load_program


def _per_joint(cmc: float, thumb_mcp: float, ip: float, abd: float, mcp: float, pip: float) -> tuple:
    kind = {"CMC_Flexion": cmc, "CMC_Abduction": cmc, "MCP_Abduction": abd, "IP_Flexion": ip,
            "PIP_Flexion": pip}
    return tuple(thumb_mcp if n == "Thumb_MCP_Flexion" else kind.get(n.split("_", 1)[1], mcp)
                 for n in uhex.JOINT_NAMES)


@dataclass(frozen=True)
class OperatorConfig:
    """Per-joint impedance of the operator's hand, (14,) each in ``uhex.JOINT_NAMES`` order.

    Defaults (order of magnitude of measured human finger joints, with the worn exo's
    links): stiffness [N m/rad] thumb CMC 0.8, thumb MCP 0.5, IP 0.25, abduction 0.4,
    MCP 0.5, PIP 0.3; damping [N m s/rad] 0.02 / 0.012 / 0.006 / 0.01 / 0.015 / 0.008;
    inertia [kg m^2] 5e-5 / 2e-5 / 8e-6 / 1e-5 / 3e-5 / 1e-5. ``limit_stiffness_nm_per_rad``:
    passive stop outside the human range. ``settle_velocity_rad_s``: an open configuration
    counts as reached below this speed.
    """

    stiffness_nm_per_rad: tuple = _per_joint(0.8, 0.5, 0.25, 0.4, 0.5, 0.3)
    damping_nm_s_per_rad: tuple = _per_joint(0.02, 0.012, 0.006, 0.01, 0.015, 0.008)
    inertia_kg_m2: tuple = _per_joint(5e-5, 2e-5, 8e-6, 1e-5, 3e-5, 1e-5)
    limit_stiffness_nm_per_rad: float = 5.0
    settle_velocity_rad_s: float = 0.05

    @classmethod
    def from_toml(cls, path: str | Path) -> "OperatorConfig":
        """Keys of this class in an ``[operator]`` table (or at the top level); the per-joint
        ones as 14 numbers or as a table ``{Joint_Name = value}`` overriding the defaults."""
        data = read_toml_table(path, "operator", what="operator config", error=SimExoError, fallback_to_top=True)
        dataclass_kwargs(cls, data, what=str(path), error=SimExoError)  # rejects unknown keys
        kw = {}
        for key, value in data.items():
            if isinstance(value, dict):
                unknown = set(value) - set(uhex.JOINT_NAMES)
                if unknown:
                    raise SimExoError(f"{path}: {key}: unknown joints {sorted(unknown)}; "
                                      f"valid: {', '.join(uhex.JOINT_NAMES)}")
                base = list(getattr(cls, key))
                for name, v in value.items():
                    base[uhex.joint_index(name)] = float(v)
                value = tuple(base)
            kw[key] = tuple(float(v) for v in value) if isinstance(value, (list, tuple)) else float(value)
        return cls(**kw)


#: Per finger (``uhex.FINGERS`` order), the indices of its joints in ``uhex.JOINT_NAMES``.
_FINGER_JOINT_INDEX = tuple(np.array([uhex.joint_index(f"{f}_{j}") for j in uhex.FINGER_JOINTS[f]])
                            for f in uhex.FINGERS)
_LOWER, _UPPER = HUMAN_LOWER_RAD.tolist(), HUMAN_UPPER_RAD.tolist()


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


@dataclass
class _Episode:
    step: StepSpec
    posture: Posture
    preshape: np.ndarray
    target: np.ndarray  # grasp posture (+ variation) [rad]
    redos_left: int


class VirtualOperator:
    """The operator: ``step(dt_s, tau_ext_nm)`` advances intention and joint dynamics.

    ``q_rad``, ``qd_rad_s``, ``q_ref_rad``: (14,); ``phase``; ``pop_events()``."""

    def __init__(self, program: Program | str | None = "power_sphere", config: OperatorConfig | None = None,
                 library: PostureLibrary | None = None, t0_s: float = 0.0) -> None:
        self.config = cfg = config or OperatorConfig()
        self._k = self._vec(cfg.stiffness_nm_per_rad, "stiffness_nm_per_rad")
        self._b = self._vec(cfg.damping_nm_s_per_rad, "damping_nm_s_per_rad")
        self._i = self._vec(cfg.inertia_kg_m2, "inertia_kg_m2")
        self._den: tuple = (None, None)  # (dt_s, the implicit step's denominator I / dt + b + k dt)
        self._close_goal_of: tuple = (None, None)  # (episode, its close goal)
        self.library = library or PostureLibrary()
        self.program = load_program(program, self.library) if isinstance(program, str) else program
        self.waiting = False
        self.reset(t0_s)

    def wait(self) -> None:
        """Rest in the start posture, the program held, until ``start()`` (a session starts
        the operator once every recorder listens)."""
        self.waiting = True

    def start(self) -> None:
        """Begin the program now (its first rest phase counts from here)."""
        self.waiting = False
        self._phase_t0 = self.t_s

    @staticmethod
    def _vec(v, what: str) -> np.ndarray:
        a = np.asarray(v, dtype=float)
        if a.shape != (uhex.N_JOINTS,) or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise SimExoError(f"OperatorConfig.{what}: expected 14 non-negative numbers, got {v!r}")
        return a

    def reset(self, t0_s: float = 0.0) -> None:
        """Back to the program's start posture at rest, at time ``t0_s``."""
        self.t_s = float(t0_s)
        self._rng = np.random.default_rng(self.program.seed if self.program else 0)
        start = self.library.open_configuration(self.program.start if self.program else "relaxed")
        self.q_rad = start.q_rad.copy()
        self.qd_rad_s = np.zeros(uhex.N_JOINTS)
        self.q_ref_rad = start.q_rad.copy()
        self.tau_ext_nm = np.zeros(uhex.N_JOINTS)
        self.phase = "rest" if self.program else "done"
        self.episode = -1  # the first episode is 0, as recordings info, keys and export number them
        self.label = ""
        self._events: list[dict] = []
        self._queue = [(s, r) for s in (self.program.steps if self.program else ()) for r in range(s.repetitions)]
        self._ep: _Episode | None = None
        self._phase_t0 = self.t_s
        self._phase_q0 = self.q_ref_rad.copy()
        self._phase_len_s = 0.0
        self._firm_since: float | None = None
        self._outcome = ""

    # --- events ------------------------------------------------------------------------
    def pop_events(self) -> list[dict]:
        """Session events since the last call (``kind``, ``episode``, ``label``, ``stamp_s``...)."""
        out, self._events = self._events, []
        return out

    def _emit(self, kind: str, **extra) -> None:
        ev = {"kind": kind, "episode": self.episode, "label": self.label, "stamp_s": self.t_s}
        if self._ep is not None and self._ep.posture.kind == "grasp":
            ev["feix_id"] = self._ep.posture.id
        ev.update(extra)
        self._events.append(ev)

    @property
    def done(self) -> bool:
        return self.phase == "done"

    # --- intention -----------------------------------------------------------------------
    def _enter(self, phase: str, length_s: float) -> None:
        self.phase, self._phase_t0, self._phase_len_s = phase, self.t_s, length_s
        self._phase_q0 = self.q_ref_rad.copy()
        self._firm_since = None

    def _start_episode(self, step: StepSpec, redos_left: int) -> None:
        posture = self.library.grasp(step.grasp) if step.grasp else self.library.open_configuration(step.open)
        target = posture.q_rad.copy()
        if self.program.variation_deg > 0:
            target += np.radians(self._rng.normal(0.0, self.program.variation_deg, uhex.N_JOINTS))
        target = np.clip(target, HUMAN_LOWER_RAD, HUMAN_UPPER_RAD)
        pre = self.library.open_configuration(posture.preshape).q_rad if posture.preshape else target
        self._ep = _Episode(step, posture, pre.copy(), target, redos_left)
        self.episode += 1
        self.label = posture.label
        self._emit("episode_start", grasp=posture.name, posture_kind=posture.kind)
        self._enter("approach", step.approach_s)

    def _close_goal(self) -> np.ndarray:
        ep = self._ep
        if not ep.step.require_force:
            return ep.target
        if self._close_goal_of[0] is ep:  # (the same every step of an episode)
            return self._close_goal_of[1]
        delta = ep.target - ep.preshape
        over = np.radians(ep.step.overshoot_deg) * np.sign(delta) * (np.abs(delta) > np.radians(2.0))
        self._close_goal_of = (ep, np.clip(ep.target + over, HUMAN_LOWER_RAD, HUMAN_UPPER_RAD))
        return self._close_goal_of[1]

    def _felt_fingers(self) -> int:
        step = self._ep.step
        tau, qd = self.tau_ext_nm.tolist(), self.qd_rad_s.tolist()  # (scalars: 5 fingers every 1 ms step)
        n = 0
        for idx in _FINGER_JOINT_INDEX:
            if (max(abs(tau[i]) for i in idx) >= step.firm_torque_nm
                    and max(abs(qd[i]) for i in idx) < step.stall_velocity_rad_s):
                n += 1
        return n

    def _update_intention(self) -> None:
        if self.waiting:
            return
        el = self.t_s - self._phase_t0
        s = _min_jerk(el / self._phase_len_s) if self._phase_len_s > 0 else 1.0
        ep = self._ep
        if self.phase == "rest":
            if el >= self._phase_len_s:
                if self._queue:
                    step, _rep = self._queue.pop(0)
                    self._start_episode(step, step.max_redos)
                else:
                    self.phase = "done"
        elif self.phase == "approach":
            goal = ep.preshape if ep.posture.kind == "grasp" else ep.target
            self.q_ref_rad = self._phase_q0 + s * (goal - self._phase_q0)
            if el >= self._phase_len_s:
                if ep.posture.kind == "grasp":
                    self._enter("close", ep.step.close_s)
                elif np.max(np.abs(self.qd_rad_s)) >= self.config.settle_velocity_rad_s:
                    self._firm_since = None
                elif self._firm_since is None:
                    self._firm_since = self.t_s
                elif self.t_s - self._firm_since >= ep.step.firm_dwell_s:  # settled for the dwell
                    self._emit("stable_grasp", felt_torque_nm=0.0)
                    self._outcome = "success"
                    self._enter("hold", ep.step.hold_s)
                if self.phase == "approach" and el >= self._phase_len_s + ep.step.timeout_s:  # never settled
                    self._outcome = "not_settled"
                    self._enter("release", ep.step.release_s)
        elif self.phase == "close":
            self.q_ref_rad = self._phase_q0 + s * (self._close_goal() - self._phase_q0)
            if ep.step.require_force:
                firm = self._felt_fingers() >= ep.step.min_fingers
            else:  # free-air posture: reached and settled
                firm = el >= self._phase_len_s and np.max(np.abs(self.qd_rad_s)) < self.config.settle_velocity_rad_s
            if firm:
                if self._firm_since is None:
                    self._firm_since = self.t_s
                elif self.t_s - self._firm_since >= ep.step.firm_dwell_s:
                    self._emit("stable_grasp", felt_torque_nm=float(np.max(np.abs(self.tau_ext_nm))))
                    self._outcome = "success"
                    self.q_ref_rad = self.q_ref_rad.copy()
                    self._enter("hold", ep.step.hold_s)
            else:
                self._firm_since = None
            if self.phase == "close" and el >= ep.step.timeout_s:
                self._outcome = "no_grasp"
                self._enter("release", ep.step.release_s)
        elif self.phase == "hold":
            if el >= self._phase_len_s:
                self._enter("release", ep.step.release_s)
        elif self.phase == "release":
            self.q_ref_rad = self._phase_q0 + s * (ep.preshape - self._phase_q0)
            if el >= self._phase_len_s:
                self._emit("episode_stop", outcome=self._outcome)
                if self._outcome != "success" and ep.step.on_failure == "discard":
                    self._emit("discard", reason=self._outcome)
                elif self._outcome != "success" and ep.step.on_failure == "redo" and ep.redos_left > 0:
                    self._emit("redo", reason=self._outcome)
                    step, left = ep.step, ep.redos_left - 1
                    self._enter("rest", step.rest_s)
                    self._start_episode(step, left)
                    return
                self._enter("rest", ep.step.rest_s)

    # --- dynamics ----------------------------------------------------------------------
    def step(self, dt_s: float, tau_ext_nm=None) -> None:
        """Advance ``dt_s`` [s] with the exo's joint torques ``tau_ext_nm`` (14,) [N m]."""
        if dt_s <= 0:
            raise SimExoError(f"VirtualOperator.step: dt_s must be > 0, got {dt_s}")
        tau = np.zeros(uhex.N_JOINTS) if tau_ext_nm is None else np.asarray(tau_ext_nm, dtype=float)
        if tau.shape != (uhex.N_JOINTS,) or not all_finite(tau):
            raise SimExoError(f"VirtualOperator.step: expected 14 finite joint torques, got {tau_ext_nm!r}")
        self.tau_ext_nm = tau
        self._update_intention()
        q, qd = self.q_rad, self.qd_rad_s
        num = self._i * qd / dt_s + self._k * (self.q_ref_rad - q) + tau
        if not all(lo <= x <= hi for lo, x, hi in zip(_LOWER, q.tolist(), _UPPER)):  # (inside: the stops add -0.0)
            num += -self.config.limit_stiffness_nm_per_rad * (np.maximum(q - HUMAN_UPPER_RAD, 0.0)
                                                              + np.minimum(q - HUMAN_LOWER_RAD, 0.0))
        if self._den[0] != dt_s:  # (the same dt every step)
            self._den = (dt_s, self._i / dt_s + self._b + self._k * dt_s)
        self.qd_rad_s = num / self._den[1]
        self.q_rad = q + dt_s * self.qd_rad_s
        self.t_s += dt_s
