"""Inverse kinematics in synergy space with self-collision constraints (paper Sec. IV).

From ``s₀`` the solver iterates ``s ← s + Δs``, each step the QP

    min_Δs  ½ Δsᵀ (JᵀJ + λI) Δs + rᵀJ Δs + w t + ½ t²
    s.t.    −G_k Δs − t ≤ d_k − margin             (pairs closer than ``activation_m``)
            L Δs − t ≤ q_max − q,  −L Δs − t ≤ q − q_min       (channel limits, q = q̄ + L s)
            Δs − t ≤ s_max − s,  −Δs − t ≤ s − s_min          (optional synergy box)
            |Δs_i| ≤ max_step,  t ≥ 0

with the task residual ``r`` and Jacobian ``J`` (a synergy target: ``r = s − s*``, ``J = I``;
fingertips: ``r = p(s) − p*``, ``J = J_tip · C · L``), the self-collision distances ``d_k``
and their synergy Jacobians ``G_k = ∂d_k/∂s`` (witness points, ``learning.self_collision``;
a pair is re-evaluated only when a bound on its motion since its last evaluation says it
may have come within ``activation_m``),
a damping ``λ`` and an elastic slack ``t`` (exact L1 penalty ``w``: zero whenever the
linearised constraints can be met) that keeps every QP feasible when ``s`` starts in
collision or outside the limits. Solved with qpsolvers' daqp backend; it
stops when ``max|Δs| < tol``. The result is converged when, in addition, every pair is at
least ``margin_m − constraint_tol_m`` apart and the channel limits hold. The channel limits
are hard (no slack) while ``s`` is inside them.

Collision-free space is not convex: from a target deep in collision the elastic iteration
can stop at a local minimum of the violation. Then ``solve`` restarts from the
``n_restarts`` collision-free anchors nearest the target (a grid over the demonstrations'
box, kept where every pair is clear by ``2 margin_m`` and the limits hold); from a feasible
start the iteration stays feasible and ends on the boundary nearest the target along its
way. The best converged run is returned; ``IKResult.restarts`` says how many were used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import qpsolvers

from hardware import svh
from learning.errors import LearningError
from learning.self_collision import SelfCollision
from sim_backend.svh_model import FINGERS, P


#: Most candidate points ``SynergyIK.anchors`` checks for collision.
MAX_ANCHOR_CANDIDATES = 2401


@dataclass(frozen=True)
class IKConfig:
    """Solver settings (SI units; synergy coordinates are in rad of channel motion).

    - ``margin_m``: distance kept between every checked pair of links [m].
    - ``activation_m``: pairs closer than this enter the QP as constraints [m].
    - ``max_step``: trust region ``|Δs_i|`` per iteration.
    - ``damping``: λ added to ``JᵀJ``.
    - ``slack_weight``: w, penalty of the elastic slack (large: constraints first).
    - ``max_iterations``, ``tol`` (on ``max|Δs|``), ``constraint_tol_m`` (accepted shortfall
      of the final distances under ``margin_m``).
    - ``use_box``: also keep ``s`` in the demonstrations' box ``[s_min_, s_max_]``.
    - ``solver``: qpsolvers backend.
    """

    margin_m: float = 1e-3
    activation_m: float = 0.01
    max_step: float = 0.4
    damping: float = 1e-6
    slack_weight: float = 1e4
    max_iterations: int = 100
    tol: float = 1e-5
    constraint_tol_m: float = 1e-5
    use_box: bool = False
    n_restarts: int = 4
    anchor_grid: int = 7
    solver: str = "daqp"

    def __post_init__(self) -> None:
        for name in ("margin_m", "activation_m", "max_step", "damping", "slack_weight", "tol", "constraint_tol_m"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0 or (name in ("max_step", "tol", "slack_weight") and v == 0):
                raise LearningError(f"IKConfig.{name} must be finite and {'> 0' if name in ('max_step', 'tol', 'slack_weight') else '>= 0'}, got {v}")
        if self.activation_m <= self.margin_m:
            raise LearningError(f"IKConfig.activation_m ({self.activation_m}) must exceed margin_m ({self.margin_m})")
        if self.max_iterations < 1:
            raise LearningError(f"IKConfig.max_iterations must be >= 1, got {self.max_iterations}")
        if self.solver not in qpsolvers.available_solvers:
            raise LearningError(f"IKConfig.solver {self.solver!r} is not installed; available: {qpsolvers.available_solvers}")


@dataclass(frozen=True)
class IKResult:
    """``s`` (l,), its channel angles ``q_rad`` (9,) [rad], ``iterations``, the smallest pair
    distance ``min_distance_m`` [m], ``limit_violation_rad`` (largest, 0 inside), the final
    ``task_error`` (‖r‖), ``converged``, the time spent in the QP solver ``qp_time_s`` and the
    number of ``restarts`` from anchors (0: solved from the given start), and
    ``total_iterations`` over every run ``solve`` made."""

    s: np.ndarray
    q_rad: np.ndarray
    iterations: int
    min_distance_m: float
    limit_violation_rad: float
    task_error: float
    converged: bool
    qp_time_s: float
    restarts: int = 0
    total_iterations: int = 0


class SynergyTarget:
    """Task: reach synergy ``s_target`` (l,): ``r = s − s*``, ``J = I``."""

    def __init__(self, s_target) -> None:
        self.s_target = np.asarray(s_target, dtype=float)

    def residual_jacobian(self, ik: "SynergyIK", s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.s_target.shape != s.shape or not np.all(np.isfinite(self.s_target)):
            raise LearningError(f"synergy target must be {s.size} finite numbers, got {self.s_target}")
        return s - self.s_target, np.eye(s.size)


class FingertipTarget:
    """Task: fingertip positions ``p_target_m`` (k, 3) [m] (hand frame) of ``fingers`` (k names of
    ``svh_model.FINGERS``): ``r = p(s) − p*`` (3k,), ``J = J_tip · C · L`` (3k, l)."""

    def __init__(self, fingers, p_target_m) -> None:
        self.fingers = tuple(fingers)
        unknown = [f for f in self.fingers if f not in FINGERS]
        if unknown:
            raise LearningError(f"unknown fingers {unknown}; valid: {', '.join(FINGERS)}")
        self.p_target_m = np.asarray(p_target_m, dtype=float).reshape(-1, 3)
        if self.p_target_m.shape[0] != len(self.fingers) or not np.all(np.isfinite(self.p_target_m)):
            raise LearningError(f"p_target_m must be ({len(self.fingers)}, 3) finite positions [m], "
                                f"got shape {np.shape(p_target_m)}")
        self.frames = tuple(f"{P}{f}_tip" for f in self.fingers)

    def positions_m(self, ik: "SynergyIK", s) -> np.ndarray:
        """Fingertip positions (k, 3) [m] at synergy ``s``."""
        pin, model, data = ik.collision._pin, ik.collision.model, ik.collision.data
        pin.framesForwardKinematics(model, data, ik.collision.q_pin(ik.space.inverse_transform(s)))
        return np.array([data.oMf[model.getFrameId(f)].translation for f in self.frames])

    def residual_jacobian(self, ik: "SynergyIK", s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pin, model, data = ik.collision._pin, ik.collision.model, ik.collision.data
        q = ik.collision.q_pin(ik.space.inverse_transform(s))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        r, rows = [], []
        for f, p in zip(self.frames, self.p_target_m):
            fid = model.getFrameId(f)
            r.append(data.oMf[fid].translation - p)
            rows.append(pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3])
        return np.concatenate(r), np.vstack(rows) @ ik.collision.coupling @ ik.space.jacobian()


class SynergyIK:
    """The iterative QP above for a fitted ``SynergySpace`` ``space`` (see module docstring).

    ``collision``: a ``SelfCollision`` to share between solvers (built from the URDF if None)."""

    def __init__(self, space, config: IKConfig | None = None, collision: SelfCollision | None = None) -> None:
        if not hasattr(space, "components_"):
            raise LearningError("SynergyIK needs a fitted SynergySpace: call fit(Q) or SynergySpace.load(path) first")
        self.space = space
        self.config = config or IKConfig()
        self.collision = collision or SelfCollision()
        self._L = space.jacobian()
        self._anchors = None

    def anchors(self) -> np.ndarray:
        """Collision-free synergy points (m, l) over the demonstrations' box (built once): a grid
        of ``anchor_grid`` points per axis, or, when that grid would exceed ``MAX_ANCHOR_CANDIDATES``
        points (l ≥ 5), as many uniform samples (seed 0)."""
        if self._anchors is None:
            c, sp = self.config, self.space
            l = sp.s_min_.size
            if c.anchor_grid**l <= MAX_ANCHOR_CANDIDATES:
                axes = [np.linspace(lo, hi, c.anchor_grid) for lo, hi in zip(sp.s_min_, sp.s_max_)]
                grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, l)
            else:
                grid = np.random.default_rng(0).uniform(sp.s_min_, sp.s_max_, (MAX_ANCHOR_CANDIDATES, l))
            grid = grid[sp.channel_limits_violation(grid).max(axis=1) == 0.0]
            free = [g for g in grid if self.collision.distances(sp.inverse_transform(g)).min() >= 2.0 * c.margin_m]
            self._anchors = np.array(free).reshape(-1, l)
        return self._anchors

    def solve(self, s_target, s0=None) -> IKResult:
        """Nearest collision-free synergy to ``s_target`` (l,), starting from ``s0`` (default the
        target), restarting from anchors if that run does not converge (see module docstring)."""
        target = SynergyTarget(np.asarray(s_target, dtype=float).reshape(-1))
        best = self.solve_task(target, target.s_target if s0 is None else s0)
        if best.converged or self.config.n_restarts == 0:
            return best
        anchors = self.anchors()
        order = np.argsort(np.linalg.norm(anchors - target.s_target, axis=1))[: self.config.n_restarts]
        qp_time, total = best.qp_time_s, best.iterations
        for k, a in enumerate(anchors[order], start=1):
            res = self.solve_task(target, a)
            qp_time += res.qp_time_s
            total += res.iterations
            if res.converged and (not best.converged or res.task_error < best.task_error):
                best = replace(res, restarts=k)
        return replace(best, qp_time_s=qp_time, total_iterations=total,
                       restarts=best.restarts if best.converged else len(order))

    def solve_task(self, task, s0) -> IKResult:
        """Minimise ``task``'s residual from ``s0`` (l,) under the constraints."""
        c = self.config
        s = np.asarray(s0, dtype=float).reshape(-1).copy()
        l = self._L.shape[1]
        if s.shape != (l,) or not np.all(np.isfinite(s)):
            raise LearningError(f"s0 must be {l} finite synergy coordinates, got {np.asarray(s0).shape}")
        qp_time, iterations = 0.0, 0
        radius, last = c.max_step, np.zeros(l)
        cache = self.collision.new_cache()
        for iterations in range(1, c.max_iterations + 1):
            r, J = task.residual_jacobian(self, s)
            P, q = self._cost(r, J)
            G, h = self._constraints(s, cache)
            lb = np.append(np.full(l, -radius), 0.0)
            ub = np.append(np.full(l, radius), np.inf)
            t0 = time.perf_counter()
            x = qpsolvers.solve_qp(P, q, G, h, lb=lb, ub=ub, solver=c.solver)
            qp_time += time.perf_counter() - t0
            if x is None:
                raise LearningError(f"the synergy IK's QP failed at iteration {iterations} (s = {s}); "
                                    "check IKConfig (max_step, slack_weight) and the synergy space")
            s = s + x[:l]
            if np.max(np.abs(x[:l])) < c.tol:
                break
            if x[:l] @ last < 0.0:  # the step turned back: zig-zag between constraints, shrink
                radius *= 0.5
            last = x[:l]
        r, _ = task.residual_jacobian(self, s)
        q9 = self.space.inverse_transform(s)
        d_min = float(self.collision.distances(q9).min())
        viol = float(np.max(self.space.channel_limits_violation(s)))
        box = float(np.max(np.maximum(self.space.s_min_ - s, 0) + np.maximum(s - self.space.s_max_, 0))) if c.use_box else 0.0
        converged = (iterations < c.max_iterations or np.max(np.abs(x[:l])) < c.tol) and \
            d_min >= c.margin_m - c.constraint_tol_m and viol <= 1e-9 and box <= 1e-9
        return IKResult(s, q9, iterations, d_min, viol, float(np.linalg.norm(r)), bool(converged), qp_time,
                        total_iterations=iterations)

    def _cost(self, r: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``P`` (l+1, l+1), ``q`` (l+1,) over ``x = [Δs, t]``."""
        c, l = self.config, J.shape[1]
        P = np.zeros((l + 1, l + 1))
        P[:l, :l] = J.T @ J + c.damping * np.eye(l)
        P[l, l] = 1.0
        return P, np.append(J.T @ r, c.slack_weight)

    def _constraints(self, s: np.ndarray, cache) -> tuple[np.ndarray, np.ndarray]:
        """``G x ≤ h`` over ``x = [Δs, t]``: collisions, channel limits, optional box."""
        c, L = self.config, self._L
        q9 = self.space.inverse_transform(s)
        _, d, Gd = self.collision.jacobian_s(self.space, s, below_m=c.activation_m, cache=cache)
        blocks = [(-Gd, d - c.margin_m), (L, svh.CHANNEL_UPPER_RAD - q9), (-L, q9 - svh.CHANNEL_LOWER_RAD)]
        if c.use_box:
            eye = np.eye(s.size)
            blocks += [(eye, self.space.s_max_ - s), (-eye, s - self.space.s_min_)]
        G = np.vstack([g for g, _ in blocks])
        h = np.concatenate([hh for _, hh in blocks])
        slack = np.ones(G.shape[0])
        slack[len(d):] = h[len(d):] < 0.0  # limits (and box) are hard while they hold
        return np.hstack([G, -slack[:, None]]), h
