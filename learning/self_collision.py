"""Self-collision distances of the SVH and their Jacobians, from pinocchio and coal.

The geometry is the URDF's collision geometry (``sim_backend/models/svh/svh.urdf``), where
each capsule is written as a cylinder and its two end spheres; ``SelfCollision`` joins each
such triple back into one ``coal.Capsule`` (the same shape MuJoCo sees) and checks the link
pairs of ``svh_description.self_collision_pairs()`` (non-adjacent links).

For a pair with signed distance ``d`` (negative: penetration depth), witness points
``p₁``, ``p₂`` (world) and unit normal ``n`` from geometry 1 to geometry 2
(``p₂ = p₁ + d n``), the distance Jacobian is

    ∂d/∂q = nᵀ (J₂(p₂) − J₁(p₁)),    J(p) = J_v − [p − o]ₓ J_ω,

with ``J_v``, ``J_ω`` the world-aligned Jacobian of the joint carrying the geometry (origin
``o``), chained to channels and synergies by ``∂q/∂q₉ = C`` (the mimic couplings, (20, 9))
and ``∂q₉/∂s = L``: ``∂d/∂s = ∂d/∂q · C · L``. ``numerical_jacobian_s`` gives the same by
central differences, as the paper computes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hardware import svh
from learning.errors import LearningError
from sim_backend import svh_model


@dataclass(frozen=True)
class Distances:
    """Signed distances ``d_m`` (P,) [m] of the checked pairs, with witness points ``p1_m``,
    ``p2_m`` (P, 3) [m] (world = hand frame) and unit normals ``normal`` (P, 3) from 1 to 2."""

    d_m: np.ndarray
    p1_m: np.ndarray
    p2_m: np.ndarray
    normal: np.ndarray


class SelfCollision:
    """The SVH's self-collision model: pinocchio model + coal geometry over non-adjacent pairs.

    ``pair_links``: (P,) link-name pairs in the order of every returned array.
    """

    def __init__(self, urdf_path: str | Path | None = None, pairs=None) -> None:
        import pinocchio as pin

        self._pin = pin
        path = str(urdf_path or svh_model.urdf_path())
        try:
            self.model = pin.buildModelFromUrdf(path)
            raw = pin.buildGeomFromUrdf(self.model, path, pin.COLLISION)
        except (ValueError, RuntimeError) as exc:
            raise LearningError(f"{path}: cannot build the SVH's collision model ({exc})") from exc
        self.data = self.model.createData()
        self.geom_model = _fuse_capsules(raw, pin)
        link_of = [self.model.frames[o.parentFrame].name for o in self.geom_model.geometryObjects]
        wanted = pairs if pairs is not None else svh_model.self_collision_pairs()
        pair_links, self._joint_pairs = [], []
        for a, b in wanted:
            ia = [i for i, n in enumerate(link_of) if n == a]
            ib = [i for i, n in enumerate(link_of) if n == b]
            if not ia or not ib:
                raise LearningError(f"self-collision pair ({a}, {b}): no collision geometry on "
                                    f"{a if not ia else b}; links with geometry: {sorted(set(link_of))}")
            for i in ia:
                for j in ib:
                    self.geom_model.addCollisionPair(pin.CollisionPair(i, j))
                    pair_links.append((a, b))
        self.pair_links = tuple(pair_links)
        self.geom_data = pin.GeometryData(self.geom_model)
        objs = self.geom_model.geometryObjects
        self._joints = np.array([[objs[p.first].parentJoint, objs[p.second].parentJoint]
                                 for p in self.geom_model.collisionPairs], dtype=int)
        # support[j, v]: dof v moves joint j (ancestors and itself); row 0 (universe) is empty
        self._support = np.zeros((self.model.njoints, self.model.nv))
        for j in range(1, self.model.njoints):
            for a in self.model.supports[j]:
                if a > 0:
                    self._support[j, self.model.joints[a].idx_v] = 1.0
        # q_pin = C q9: pinocchio's joint order from the SVH's couplings (mimics included)
        a = svh.coupling_matrix()
        self.coupling = np.zeros((self.model.nq, svh.N_CHANNELS))
        for row, name in enumerate(svh.JOINT_FULL_NAMES):
            jid = self.model.getJointId(name)
            if jid >= self.model.njoints:
                raise LearningError(f"{path}: joint {name} is missing; regenerate with python -m sim_backend.svh_model")
            self.coupling[self.model.joints[jid].idx_q] = a[row]
        self._reach = self._pair_reach()

    def _pair_reach(self) -> np.ndarray:
        """``R`` (P, nv) [m/rad]: moving dof v by δ changes pair k's distance by at most
        ``R[k, v] |δ|``. Only joints that move one side and not the other count (a common
        ancestor moves both rigidly); ``R`` is the chain length from that joint's origin to
        the geometry's joint plus the geometry's bounding radius there, constant in q."""
        pin, m = self._pin, self.model
        d0 = m.createData()
        pin.forwardKinematics(m, d0, np.zeros(m.nq))
        objs = self.geom_model.geometryObjects

        def reach_from(g) -> dict[int, float]:
            o = objs[g]
            o.geometry.computeLocalAABB()
            extent = float(np.linalg.norm(o.placement.act(o.geometry.aabb_center)) + o.geometry.aabb_radius)
            out, chain, j = {}, 0.0, o.parentJoint
            while j > 0:
                out[j] = chain + extent
                parent = m.parents[j]
                chain += float(np.linalg.norm(d0.oMi[j].translation - d0.oMi[parent].translation))
                j = parent
            return out

        reach = [reach_from(g) for g in range(len(objs))]
        R = np.zeros((len(self.geom_model.collisionPairs), m.nv))
        for k, cp in enumerate(self.geom_model.collisionPairs):
            ra, rb = reach[cp.first], reach[cp.second]
            for j in set(ra) ^ set(rb):
                R[k, m.joints[j].idx_v] = ra.get(j, rb.get(j))
        return R

    @property
    def n_pairs(self) -> int:
        return len(self.pair_links)

    def new_cache(self) -> "PairCache":
        """An empty ``PairCache`` for a sequence of nearby ``evaluate`` calls."""
        return PairCache(self.n_pairs, self.model.nq)

    def q_pin(self, q9_rad) -> np.ndarray:
        """Pinocchio configuration (20,) [rad] of channel angles (9,) [rad]."""
        q9 = np.asarray(q9_rad, dtype=float).reshape(-1)
        if q9.shape != (svh.N_CHANNELS,) or not np.all(np.isfinite(q9)):
            raise LearningError(f"expected {svh.N_CHANNELS} finite channel angles [rad] "
                                f"({', '.join(svh.CHANNEL_NAMES)}), got {np.asarray(q9_rad).shape}")
        return self.coupling @ q9

    def distances(self, q9_rad) -> np.ndarray:
        """Signed distances (P,) [m] of every checked pair at channel angles (9,) [rad]."""
        self._pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, self.q_pin(q9_rad))
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def evaluate(self, q9_rad, below_m: float = np.inf, cache: "PairCache | None" = None) -> tuple[np.ndarray, Distances]:
        """(indices, ``Distances``) of the pairs closer than ``below_m`` [m] at (9,) [rad].

        With a ``cache`` (of earlier calls on the way to ``q9_rad``), a pair is only
        re-evaluated when its lower bound ``d_cached − Σ R |q − q_cached|`` (``_pair_reach``)
        falls under ``below_m``: the others cannot be closer than ``below_m``."""
        if cache is None:
            d = self.distances(q9_rad)
            idx = [int(k) for k in np.flatnonzero(d < below_m)]
        else:
            pin = self._pin
            q = self.q_pin(q9_rad)
            need = np.flatnonzero(cache.lower_bound_m(q, self._reach) < below_m)
            pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, q)
            d = np.full(self.n_pairs, np.inf)
            for k in need.tolist():
                d[k] = pin.computeDistance(self.geom_model, self.geom_data, k).min_distance
            cache.d_m[need], cache.q_ref[need] = d[need], q
            idx = [int(k) for k in need[d[need] < below_m]]
        res = self.geom_data.distanceResults
        p1 = np.array([res[k].getNearestPoint1() for k in idx]).reshape(-1, 3)
        p2 = np.array([res[k].getNearestPoint2() for k in idx]).reshape(-1, 3)
        n = np.array([res[k].normal for k in idx]).reshape(-1, 3)
        return np.array(idx, dtype=int), Distances(d[idx], p1, p2, n)

    def jacobian_q(self, q9_rad, idx, dist: Distances) -> np.ndarray:
        """Analytic ``∂d/∂q₉`` (len(idx), 9) [m/rad] of pairs ``idx`` from their witness points.

        With pinocchio's world-frame joint Jacobians ``J = [J_v; J_ω]`` (a point p moves at
        ``J_v + ω × p``), each side adds ``± (nᵀ J_v + (p × n)ᵀ J_ω)`` over its joint's support."""
        self._pin.computeJointJacobians(self.model, self.data, self.q_pin(q9_rad))
        J = self.data.J  # (6, nv), world frame
        idx = np.asarray(idx, dtype=int)
        out = np.zeros((idx.size, self.model.nv))
        for side, p, sign in ((0, dist.p1_m, -1.0), (1, dist.p2_m, 1.0)):
            w = np.hstack([dist.normal, _cross(p, dist.normal)])  # (k, 6)
            out += sign * (w @ J) * self._support[self._joints[idx, side]]
        return out @ self.coupling

    def jacobian_s(self, space, s, idx=None, below_m: float = np.inf,
                   cache: "PairCache | None" = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indices, d (k,) [m], analytic ``∂d/∂s`` (k, l)) of the pairs closer than ``below_m``
        at synergy ``s`` of ``space`` (``cache``: see ``evaluate``)."""
        q9 = space.inverse_transform(np.asarray(s, dtype=float))
        k, dist = self.evaluate(q9, below_m, cache)
        if idx is not None:
            keep = np.isin(k, idx)
            k, dist = k[keep], Distances(*(x[keep] for x in (dist.d_m, dist.p1_m, dist.p2_m, dist.normal)))
        return k, dist.d_m, self.jacobian_q(q9, k, dist) @ space.jacobian()

    def numerical_jacobian_s(self, space, s, eps: float = 1e-6) -> np.ndarray:
        """``∂d/∂s`` (P, l) of every pair by central differences of step ``eps`` (the paper's way)."""
        s = np.asarray(s, dtype=float)
        cols = []
        for i in range(s.size):
            e = np.zeros_like(s)
            e[i] = eps
            cols.append((self.distances(space.inverse_transform(s + e))
                         - self.distances(space.inverse_transform(s - e))) / (2.0 * eps))
        return np.column_stack(cols)


class PairCache:
    """Each pair's last evaluated distance ``d_m`` (P,) [m] and the configuration ``q_ref``
    (P, nq) it was evaluated at; a fresh cache (``-inf``) makes ``evaluate`` check every pair."""

    def __init__(self, n_pairs: int, nq: int) -> None:
        self.d_m = np.full(n_pairs, -np.inf)
        self.q_ref = np.zeros((n_pairs, nq))

    def lower_bound_m(self, q: np.ndarray, reach: np.ndarray) -> np.ndarray:
        """Lower bound (P,) [m] of every pair's distance at ``q`` (20,)."""
        return self.d_m - np.sum(reach * np.abs(q - self.q_ref), axis=1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a × b`` of (k, 3) arrays (np.cross's overhead dominates at this size)."""
    return np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])


def _fuse_capsules(raw, pin):
    """A copy of the URDF geometry with each (sphere, sphere, cylinder) triple of one radius
    whose spheres sit on the cylinder's end centres joined into one ``coal.Capsule``."""
    import coal

    objs = list(raw.geometryObjects)
    out = pin.GeometryModel()
    i = 0
    while i < len(objs):
        o = objs[i]
        tri = objs[i:i + 3]
        if (len(tri) == 3 and [type(t.geometry) for t in tri] == [coal.Sphere, coal.Sphere, coal.Cylinder]
                and len({t.parentFrame for t in tri}) == 1):
            cyl = tri[2]
            r, h = cyl.geometry.radius, cyl.geometry.halfLength
            ends = [cyl.placement.act(np.array([0.0, 0.0, z])) for z in (-h, h)]
            centres = [t.placement.translation for t in tri[:2]]
            same_r = all(abs(t.geometry.radius - r) < 1e-9 for t in tri[:2])
            at_ends = min(np.linalg.norm(ends[0] - centres[0]) + np.linalg.norm(ends[1] - centres[1]),
                          np.linalg.norm(ends[0] - centres[1]) + np.linalg.norm(ends[1] - centres[0])) < 1e-7
            if same_r and at_ends:
                out.addGeometryObject(pin.GeometryObject(cyl.name, cyl.parentJoint, cyl.parentFrame,
                                                         cyl.placement, coal.Capsule(r, 2.0 * h)))
                i += 3
                continue
        out.addGeometryObject(pin.GeometryObject(o.name, o.parentJoint, o.parentFrame, o.placement, o.geometry))
        i += 1
    return out
