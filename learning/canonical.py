"""Choosing and building the canonical model of a category from its training clouds.

* :func:`medoid_index`: the instance closest to all others, ``argmin_i Σ_j chamfer(c_i - ĉ_i, c_j - ĉ_j)``
  (each cloud centred on its xy centroid, bottom kept: the instances stand on a table).
* :func:`mean_shape`: a dense, denoised mean shape. Given the fitted fields ``T_i(C) = C + G W_i``
  of a start canonical C onto every training cloud, each training point ``p`` is taken back to the
  canonical frame by the displacement of its nearest deformed canonical point,
  ``p - (T_i(C)_m - C_m)`` (the inverse of a smooth field, to first order); the union of all of them
  is the category's mean shape seen densely, and a local mean over the ``k`` nearest neighbours
  takes the sensor noise down by about √k. A sparse scan's holes are filled by the other scans.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def centred_xy(cloud: np.ndarray) -> np.ndarray:
    """The cloud moved so that its xy centroid is at the origin (z kept)."""
    out = np.array(cloud, dtype=float)
    out[:, :2] -= out[:, :2].mean(axis=0)
    return out


def medoid_index(clouds: list[np.ndarray]) -> int:
    """Index of the cloud with the smallest summed symmetric Chamfer distance to all others."""
    c = [centred_xy(x) for x in clouds]
    trees = [cKDTree(x) for x in c]
    n = len(c)
    D = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            D[i, j] = D[j, i] = 0.5 * (trees[j].query(c[i])[0].mean() + trees[i].query(c[j])[0].mean())
    return int(np.argmin(D.sum(axis=1)))


def mean_shape(canonical: np.ndarray, deformed: list[np.ndarray], clouds: list[np.ndarray],
               k_smooth: int = 8) -> np.ndarray:
    """Dense mean shape (Σ N_i, 3) from the canonical points C (M, 3), their fitted positions on each
    training cloud ``deformed[i]`` (M, 3) and the clouds ``clouds[i]`` (N_i, 3)."""
    warped = []
    for TY, X in zip(deformed, clouds):
        _, m = cKDTree(TY).query(X)
        warped.append(X - (TY[m] - canonical[m]))
    P = np.vstack(warped)
    k = min(k_smooth, len(P))
    if k <= 1:
        return P
    _, nn = cKDTree(P).query(P, k=k)
    return P[nn].mean(axis=1)
