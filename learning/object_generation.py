"""Automatic generation of object instances from a canonical model (paper Sec. V-B).

A category defines, per part of the object, a sequence of operations whose activations are
drawn from a multivariate Gaussian ``a ~ N(mean, cov)``; the operations are applied in
sequence to the part's points (mesh vertices or a point cloud alike, about the part's
pivot ``o``), then constraints on the whole result accept or reject the sample.

Operations (``p`` a point, ``s`` or ``t`` the activation):

- ``scale_global``, ``scale_x``, ``scale_y``, ``scale_z``, ``scale_xy``, ``scale_xz``,
  ``scale_yz``: ``p_i' = o_i + s (p_i - o_i)`` on the named axes (``s = 1``: identity).
- ``projective_xy``, ``projective_xz``, ``projective_yz``: a taper of the named plane's
  cross-sections along the third axis ``c``, as a true projective map (lines stay lines, so
  convex pieces stay convex): with ``u = (c - o_c) / L`` (``L`` = the reference model's
  largest ``|c - o_c|``), ``k = 1 / (1 + t) - 1`` and ``w = 1 + k u``:
  ``a' = o_a + (a - o_a) / w`` for the two plane axes, ``u' = (1 + k) u / w``. Points at
  ``u = 0`` and ``u = 1`` keep their ``c``; the cross-section at ``u = 1`` is scaled by
  ``1 + t`` (``t = 0``: identity). ``w`` must stay positive on the model.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from scipy.stats import norm

from learning.errors import GenerationError

SCALE_AXES = {
    "scale_global": (0, 1, 2), "scale_x": (0,), "scale_y": (1,), "scale_z": (2,),
    "scale_xy": (0, 1), "scale_xz": (0, 2), "scale_yz": (1, 2),
}
PROJECTIVE_AXES = {"projective_xy": ((0, 1), 2), "projective_xz": ((0, 2), 1), "projective_yz": ((1, 2), 0)}
OPERATIONS = tuple(SCALE_AXES) + tuple(PROJECTIVE_AXES)


def apply_operation(points: np.ndarray, op: str, activation: float, pivot_m=(0.0, 0.0, 0.0),
                    ref_length_m: np.ndarray | None = None) -> np.ndarray:
    """One operation on points (N, 3) about ``pivot_m``; ``ref_length_m`` (3,) for projective ones."""
    p = np.array(points, dtype=np.float64)
    o = np.asarray(pivot_m, dtype=np.float64)
    if op in SCALE_AXES:
        axes = list(SCALE_AXES[op])
        p[:, axes] = o[axes] + activation * (p[:, axes] - o[axes])
        return p
    if op in PROJECTIVE_AXES:
        plane, c = PROJECTIVE_AXES[op]
        if activation <= -1.0:
            raise GenerationError(f"{op}: activation {activation} must be > -1 (cross-section scale 1 + t)")
        length = np.max(np.abs(p[:, c] - o[c])) if ref_length_m is None else ref_length_m[c]
        if length <= 0:
            raise GenerationError(f"{op}: the model has no extent along axis {'xyz'[c]}")
        k = 1.0 / (1.0 + activation) - 1.0
        u = (p[:, c] - o[c]) / length
        w = 1.0 + k * u
        if np.any(w <= 1e-6):
            raise GenerationError(f"{op}: activation {activation} folds the model (projective w <= 0)")
        for a in plane:
            if a != c:
                p[:, a] = o[a] + (p[:, a] - o[a]) / w
        p[:, c] = o[c] + length * (1.0 + k) * u / w
        return p
    raise GenerationError(f"unknown operation {op!r}; valid operations: {', '.join(OPERATIONS)}")


@dataclass(frozen=True)
class Part:
    """A part of an object with its own operations and activation Gaussian.

    operations: names from ``OPERATIONS`` applied in this order.
    mean: (K,) activation means; cov: (K, K) covariance (default zero: deterministic).
    pivot_m: (3,) the point the part is scaled/tapered about (object frame).
    """

    name: str
    operations: tuple[str, ...]
    mean: tuple[float, ...]
    cov: np.ndarray | None = None
    pivot_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        unknown = [op for op in self.operations if op not in OPERATIONS]
        if unknown:
            raise GenerationError(f"part {self.name!r}: unknown operations {unknown}; valid: {', '.join(OPERATIONS)}")
        k = len(self.operations)
        if len(self.mean) != k:
            raise GenerationError(f"part {self.name!r}: mean has {len(self.mean)} values for {k} operations")
        cov = np.zeros((k, k)) if self.cov is None else np.asarray(self.cov, dtype=np.float64)
        if cov.shape != (k, k) or not np.allclose(cov, cov.T) or np.linalg.eigvalsh(cov).min() < -1e-12:
            raise GenerationError(f"part {self.name!r}: cov must be a symmetric PSD ({k}, {k}) matrix")
        object.__setattr__(self, "cov", cov)

    def sample(self, rng: np.random.Generator, strata: np.ndarray | None = None, n_strata: int = 0,
               spread: float = 1.0) -> np.ndarray:
        """Activations (K,) ~ N(mean, spread² cov); with ``strata`` (K,) integers in [0, n_strata):
        drawn within those quantile strata of the standard normal, z_k = Φ⁻¹((strata_k + u_k) /
        n_strata), u_k ~ U(0, 1), then mean + spread cov^½ z (a Latin-hypercube design when the
        strata of n instances are permutations of 0..n-1). ``spread`` > 1 reaches further into
        the tails (a training design that covers the category's extremes)."""
        if strata is None:
            return rng.multivariate_normal(np.asarray(self.mean, float), spread**2 * self.cov, method="eigh")
        w, V = np.linalg.eigh(self.cov)
        root = spread * V * np.sqrt(np.clip(w, 0.0, None))
        z = norm.ppf((np.asarray(strata, float) + rng.uniform(size=len(self.mean))) / n_strata)
        return np.asarray(self.mean, float) + root @ z


@dataclass(frozen=True)
class Constraint:
    """A named test on a generated model: ``test(points (N, 3)) -> bool`` (True = accept)."""

    name: str
    test: Callable[[np.ndarray], bool]

    def __call__(self, points: np.ndarray) -> bool:
        return bool(self.test(points))


def max_extent(max_m: Sequence[float]) -> Constraint:
    """Reject models whose bounding box exceeds ``max_m`` (x, y, z) [m]."""
    bound = np.asarray(max_m, float)
    return Constraint(f"max_extent{tuple(bound)}", lambda p: bool(np.all(np.ptp(p, axis=0) <= bound)))


def min_extent(min_m: Sequence[float]) -> Constraint:
    """Reject models whose bounding box is smaller than ``min_m`` (x, y, z) [m]."""
    bound = np.asarray(min_m, float)
    return Constraint(f"min_extent{tuple(bound)}", lambda p: bool(np.all(np.ptp(p, axis=0) >= bound)))


@dataclass
class ObjectGenerator:
    """Sample instances of a category from a canonical model by constrained operations.

    ``labels`` (N,) give each point's part name (None: every point belongs to the first part).
    Reference lengths of projective operations come from ``reference`` points (the canonical
    model) so that a mesh and its collision pieces deform identically.
    """

    parts: Sequence[Part]
    constraints: Sequence[Constraint] = ()
    max_tries: int = 1000
    rejections_: dict = field(default_factory=dict)

    def sample_activations(self, rng: np.random.Generator, strata: dict | None = None,
                           n_strata: int = 0, spread: float = 1.0) -> dict[str, np.ndarray]:
        """{part name: activations (K,)} for every part (``strata``: {part name: (K,)}, see ``Part.sample``)."""
        return {part.name: part.sample(rng, None if strata is None else strata[part.name], n_strata, spread)
                for part in self.parts}

    def latin_hypercube(self, n: int, rng: np.random.Generator) -> list[dict]:
        """Strata of ``n`` instances, one dict {part name: (K,)} each: every activation's column
        is a random permutation of 0..n-1, so the n instances cover each activation's n
        quantile strata once (a Latin hypercube over the activation Gaussian)."""
        perms = {part.name: np.stack([rng.permutation(n) for _ in part.mean], axis=1) for part in self.parts}
        return [{name: p[i] for name, p in perms.items()} for i in range(n)]

    def apply(self, points: np.ndarray, activations: dict, labels: np.ndarray | None = None,
              reference: np.ndarray | None = None, reference_labels: np.ndarray | None = None) -> np.ndarray:
        """Points (N, 3) after every part's operations, in sequence."""
        points = np.asarray(points, dtype=np.float64)
        reference = points if reference is None else np.asarray(reference, float)
        if reference is points:
            reference_labels = labels
        out = points.copy()
        for part in self.parts:
            mask = self._mask(labels, part, len(points))
            ref_mask = self._mask(reference_labels, part, len(reference))
            if not np.any(mask):
                continue
            ref = reference[ref_mask] if np.any(ref_mask) else points[mask]
            p = out[mask]
            for op, a in zip(part.operations, activations[part.name]):
                ref_length = np.max(np.abs(ref - np.asarray(part.pivot_m)), axis=0)
                p = apply_operation(p, op, float(a), part.pivot_m, ref_length)
                ref = apply_operation(ref, op, float(a), part.pivot_m, ref_length)
            out[mask] = p
        return out

    def sample(self, points: np.ndarray, random_state=None, labels=None, strata: dict | None = None,
               n_strata: int = 0, spread: float = 1.0) -> tuple[np.ndarray, dict]:
        """One accepted instance: (points (N, 3), activations), within ``strata`` when given
        (a rejected draw is redrawn in the same strata; ``spread`` see ``Part.sample``);
        GenerationError after ``max_tries``."""
        rng = np.random.default_rng(random_state)
        for _ in range(self.max_tries):
            activations = self.sample_activations(rng, strata, n_strata, spread)
            try:
                generated = self.apply(points, activations, labels)
            except GenerationError:
                self._reject("degenerate operation")
                continue
            failed = [c.name for c in self.constraints if not c(generated)]
            if not failed:
                return generated, activations
            for name in failed:
                self._reject(name)
        raise GenerationError(f"no sample met the constraints in {self.max_tries} tries; rejections by "
                              f"constraint: {self.rejections_}; widen the constraints or narrow the Gaussian")

    def generate(self, points, n: int, random_state=None, labels=None) -> list[tuple[np.ndarray, dict]]:
        """``n`` accepted instances, deterministic for a given ``random_state``."""
        rng = np.random.default_rng(random_state)
        return [self.sample(points, rng, labels) for _ in range(n)]

    def _reject(self, name: str) -> None:
        self.rejections_[name] = self.rejections_.get(name, 0) + 1

    def _mask(self, labels, part: Part, n: int) -> np.ndarray:
        if labels is None:
            return np.full(n, part is self.parts[0])
        return np.asarray(labels) == part.name


def deform_object(obj, generator: ObjectGenerator, activations: dict, name: str | None = None):
    """A ``SimObject`` whose mesh and convex collision pieces are deformed by ``activations``.

    Mesh collision pieces map through the same (convexity-preserving) operations; a sphere
    primitive is allowed only under a uniform scale. Mass scales with volume (same density).
    """
    ref = obj.vertices_m
    verts = generator.apply(ref, activations)
    collision = []
    for geom in obj.collision:
        if geom.kind == "mesh":
            collision.append(replace(geom, vertices_m=generator.apply(geom.vertices_m, activations, reference=ref)))
        elif geom.kind == "sphere":
            r = geom.size[0]
            probe = np.asarray(geom.pos_m) + np.vstack([np.zeros(3), r * np.eye(3)])
            moved = generator.apply(probe, activations, reference=ref)
            radii = np.linalg.norm(moved[1:] - moved[0], axis=1)
            if np.ptp(radii) > 1e-9 * max(r, 1.0):
                raise GenerationError("a sphere primitive deforms only under a uniform scale; "
                                      f"the activations give radii {radii}")
            collision.append(replace(geom, pos_m=tuple(moved[0]), size=(float(radii[0]),)))
        else:
            raise GenerationError(f"collision geom {geom.kind!r} cannot be deformed; use convex mesh pieces")
    deformed = replace(obj, vertices_m=verts, collision=tuple(collision))
    mass = obj.mass_kg * deformed.volume_m3() / obj.volume_m3()
    params = dict(obj.params, activations={k: [float(x) for x in v] for k, v in activations.items()})
    return replace(deformed, name=name or obj.name, mass_kg=float(mass), params=params)
