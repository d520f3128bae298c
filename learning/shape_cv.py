"""Choosing a shape space's CPD settings and latent dimension by cross-validation on its training clouds.

The training clouds are split into ``n_folds`` folds. For each candidate ``(β, λ)`` a space with the
largest latent dimension asked for is built from the other folds (the medoid as start, the mean shape as
canonical model: :mod:`learning.canonical`) and truncated to each latent dimension ``K``
(:meth:`ShapeSpace.with_latent_dim`). Each held-out cloud is cut into its half views
(:func:`learning.sparse_scans.half_views`); each view is reconstructed (:func:`infer_shape`, the table at
``table_z_m``) and scored by the symmetric Chamfer distance to the whole held-out cloud. The score of
``(β, λ, K)`` is the mean over every held-out view; the lowest wins. No test view is ever looked at:
the clouds given are the training set.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from learning.canonical import medoid_index
from learning.errors import ShapeSpaceError
from learning.shape_inference import InferenceConfig, chamfer_distance, infer_shape
from learning.shape_space import ShapeSpace, ShapeSpaceConfig, ShapeSpaceWarning
from learning.sparse_scans import half_views


@dataclass(frozen=True)
class CVResult:
    """scores: {(β, λ, K): mean held-out half-view Chamfer [m]}; best: the (β, λ, K) of the lowest."""

    scores: dict
    best: tuple

    def config(self, base: ShapeSpaceConfig | None = None) -> ShapeSpaceConfig:
        """``base`` (default: canonical="mean") with the winning β, λ and latent dimension."""
        beta, lam, k = self.best
        return replace(base or ShapeSpaceConfig(canonical="mean"), beta=beta, lam=lam, latent_dim=k)


def folds(n: int, n_folds: int, random_state=0) -> list[np.ndarray]:
    """``n_folds`` disjoint index sets covering range(n), from a seeded permutation."""
    if not 2 <= n_folds <= n:
        raise ShapeSpaceError(f"need 2 <= n_folds <= {n} clouds, got {n_folds}")
    return np.array_split(np.random.default_rng(random_state).permutation(n), n_folds)


def cross_validate(clouds, betas=(1.0, 2.0, 4.0), lams=(2.0,), latent_dims=(2, 3, 4), n_folds: int = 2,
                   base: ShapeSpaceConfig | None = None, inference: InferenceConfig | None = None,
                   table_z_m: float = 0.0, random_state=0) -> CVResult:
    """Cross-validated half-view reconstruction error of every (β, λ, K) on the training ``clouds``."""
    base = base or ShapeSpaceConfig(canonical="mean")
    inference = inference or InferenceConfig()
    parts = folds(len(clouds), n_folds, random_state)
    k_max = max(latent_dims)
    if min(len(clouds) - len(p) for p in parts) < k_max + 1:
        raise ShapeSpaceError(f"{len(clouds)} clouds in {n_folds} folds leave too few to span {k_max} latents; "
                              "use fewer folds or smaller latent_dims")
    errors = {(b, lam, k): [] for b in betas for lam in lams for k in latent_dims}
    for b in betas:
        for lam in lams:
            for held in parts:
                train = [clouds[i] for i in range(len(clouds)) if i not in set(held.tolist())]
                with warnings.catch_warnings():  # the fit-quality warning of a candidate is a score, not news
                    warnings.simplefilter("ignore", ShapeSpaceWarning)
                    full = ShapeSpace(replace(base, beta=b, lam=lam, latent_dim=k_max)).fit(
                        train[medoid_index(train)], train)
                for k in latent_dims:
                    space = full if k == k_max else full.with_latent_dim(k)
                    for i in held:
                        for _, view in half_views(clouds[i]):
                            res = infer_shape(space, view, inference, table_z_m=table_z_m)
                            errors[(b, lam, k)].append(chamfer_distance(res.model_m, clouds[i]))
    scores = {key: float(np.mean(v)) for key, v in errors.items()}
    return CVResult(scores, min(scores, key=scores.get))
