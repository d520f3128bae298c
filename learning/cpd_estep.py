"""CPD E-step: posteriors of the data under a Gaussian mixture, dense or truncated (KD-tree).

The data ``X`` (N, D) and the centroids ``TY`` (M, D) with one variance σ² and a uniform outlier
weight ``w`` give ``P[m, n] = exp(-|x_n - y_m|² / 2σ²) / (Σ_k exp(-|x_n - y_k|² / 2σ²) + c)``,
``c = (2πσ²)^(D/2) · w / (1 - w) · M / N``. Only ``P1 = P 1``, ``Pt1 = Pᵀ 1`` and ``PX = P X`` are
kept.

* :func:`e_step`: every pair, column chunk by column chunk (O(M·chunk) memory); each column is
  shifted by its largest exponent, so tiny σ² do not underflow.
* :func:`e_step_truncated`: for each ``x_n`` only the centroids with
  ``|x_n - y|² ≤ d0_n² + 2σ² ln(1/ε)`` (``d0_n`` its nearest centroid), found by a KD-tree: every
  dropped term is below ``ε`` times the column's largest, so each posterior changes by at most
  ``M ε`` relative. O((M + N) log M + nnz) instead of O(M N).
* :func:`e_step_auto`: the truncated step once the truncation radius is small against the cloud.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: relative weight below which a posterior term is dropped by the truncated E-step
TRUNCATION_EPS = 1e-10
#: the truncated E-step is used when its radius is below this fraction of the centroids' RMS radius
TRUNCATE_BELOW = 0.35


@dataclass
class Posteriors:
    """Sufficient statistics of one E-step: ``P1`` (M,), ``Pt1`` (N,), ``PX`` (M, D), ``Np = Σ P1``,
    ``log_sum`` = Σ_n log(Σ_m exp(-|x_n - y_m|²/2σ²) + c)."""

    P1: np.ndarray
    Pt1: np.ndarray
    PX: np.ndarray
    Np: float
    log_sum: float


def outlier_log_c(sigma2: float, w: float, M: int, N: int, D: int, volume: float | None = None) -> float:
    """log c of the uniform outlier term (-inf without outliers). CPD's ``c`` takes the uniform
    density as 1/N, right for sets normalised to unit size; ``volume`` [units^D] uses 1/volume instead
    (``c = (2πσ²)^(D/2) w/(1-w) M / volume``), right in any unit."""
    if w <= 0:
        return -math.inf
    return (0.5 * D * math.log(2 * math.pi * sigma2) + math.log(w / (1 - w))
            + math.log(M / (N if volume is None else volume)))


def e_step(X: np.ndarray, TY: np.ndarray, sigma2: float, w: float = 0.0, chunk_elements: int = 1 << 17,
           dtype=np.float64, volume: float | None = None) -> Posteriors:
    """CPD posteriors of the data ``X`` (N, D) under the centroids ``TY`` (M, D), column chunk by chunk.

    One product of augmented matrices gives the exponents ``-|x - y|² / 2σ²`` of a chunk; each
    column is shifted by its maximum before ``exp`` and a second product gives ``PX`` and ``P1``.
    ``dtype=np.float32`` halves the cost of the products and ``exp``; the exponents then carry an
    absolute error of about 1e-7 max|x|²/σ² (sums stay float64). ``volume``: see :func:`outlier_log_c`.
    """
    M, D = TY.shape
    N = X.shape[0]
    log_c = outlier_log_c(sigma2, w, M, N, D, volume)
    A = np.empty((M, D + 2))  # [y/σ², -|y|²/2σ², 1]
    A[:, :D] = TY / sigma2
    A[:, D] = -0.5 * np.einsum("ij,ij->i", TY, TY) / sigma2
    A[:, D + 1] = 1.0
    B = np.empty((N, D + 2))  # [x, 1, -|x|²/2σ²]
    B[:, :D] = X
    B[:, D] = 1.0
    B[:, D + 1] = -0.5 * np.einsum("ij,ij->i", X, X) / sigma2
    Xa = B[:, : D + 1]  # [x, 1]: K @ Xa gives (PX, P1) together
    PXa = np.zeros((M, D + 1))
    Pt1 = np.empty(N)
    log_sum = 0.0
    step = max(1, chunk_elements // M)
    A32, B32, Xa32 = (A, B, Xa) if dtype == np.float64 else (A.astype(dtype), B.astype(dtype), Xa.astype(dtype))
    for lo in range(0, N, step):
        K = A32 @ B32[lo:lo + step].T
        kmax = K.max(axis=0)
        K -= kmax
        np.maximum(K, -60.0, out=K)  # e^-60 ≈ 1e-26 of the column's largest: no slow subnormals
        np.exp(K, out=K)  # exp(-(d_mn - d_min,n) / 2σ²) up to rounding, max 1 per column
        s = K.sum(axis=0, dtype=np.float64)
        log_denom = np.logaddexp(np.log(s), log_c - kmax)
        log_sum += float(np.sum(log_denom + kmax))
        inv = np.exp(-log_denom)
        Pt1[lo:lo + step] = s * inv
        PXa += K @ (Xa32[lo:lo + step] * inv[:, None].astype(dtype))
    P1 = PXa[:, D].copy()
    return Posteriors(P1, Pt1, PXa[:, :D].copy(), float(P1.sum()), log_sum)


def e_step_truncated(X: np.ndarray, TY: np.ndarray, sigma2: float, w: float = 0.0, eps: float = TRUNCATION_EPS,
                     tree: cKDTree | None = None) -> Posteriors:
    """The posteriors of :func:`e_step` without the terms below ``eps`` times each column's largest."""
    M, D = TY.shape
    N = X.shape[0]
    tree = cKDTree(TY) if tree is None else tree
    d0, _ = tree.query(X, k=1)
    d0sq = d0 * d0
    pairs = neighbour_pairs(tree, X, np.sqrt(d0sq + 2.0 * sigma2 * math.log(1.0 / eps)) * (1 + 1e-12) + 1e-300)
    rows, cols = pairs
    diff = X[rows] - TY[cols]
    e = np.einsum("ij,ij->i", diff, diff)
    e -= d0sq[rows]
    e *= -0.5 / sigma2
    np.exp(e, out=e)
    s = np.bincount(rows, e, minlength=N)
    shift = 0.5 * d0sq / sigma2  # the column's largest exponent is -shift
    log_denom = np.logaddexp(np.log(s), outlier_log_c(sigma2, w, M, N, D) + shift)
    inv = np.exp(-log_denom)
    p = e * inv[rows]
    P1 = np.bincount(cols, p, minlength=M)
    PX = np.empty((M, D))
    for d in range(D):
        PX[:, d] = np.bincount(cols, p * X[rows, d], minlength=M)
    return Posteriors(P1, s * inv, PX, float(P1.sum()), float(np.sum(log_denom - shift)))


def neighbour_pairs(tree: cKDTree, points: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols): every (i, j) with ``|points_i - tree.data_j| ≤ radius_i``.

    The points with a radius up to twice the median go through one C-level pair search at that
    radius (then filtered); the few others through per-point ball queries.
    """
    r_common = 2.0 * float(np.median(radius))
    common = radius <= r_common
    idx = np.flatnonzero(common)
    pairs = tree.sparse_distance_matrix(cKDTree(points[idx]), r_common, output_type="ndarray")
    keep = pairs["v"] <= radius[idx][pairs["j"]]
    rows, cols = [idx[pairs["j"][keep]]], [pairs["i"][keep]]
    rest = np.flatnonzero(~common)
    if len(rest):
        lists = tree.query_ball_point(points[rest], radius[rest], return_sorted=False)
        counts = np.fromiter((len(a) for a in lists), dtype=np.int64, count=len(lists))
        rows.append(np.repeat(rest, counts))
        cols.append(np.fromiter((j for a in lists for j in a), dtype=np.int64, count=int(counts.sum())))
    return np.concatenate(rows), np.concatenate(cols)


def truncation_radius(sigma2: float, eps: float = TRUNCATION_EPS) -> float:
    """Radius beyond the nearest centroid at which the truncated E-step drops terms: σ √(2 ln 1/ε)."""
    return math.sqrt(2.0 * sigma2 * math.log(1.0 / eps))


def e_step_auto(X: np.ndarray, TY: np.ndarray, sigma2: float, w: float = 0.0, chunk_elements: int = 1 << 17,
                scale: float | None = None) -> Posteriors:
    """:func:`e_step_truncated` once its radius is below ``TRUNCATE_BELOW`` × ``scale`` (default: the
    centroids' RMS radius) and the sets are large enough to gain from it, else :func:`e_step`."""
    M, N = TY.shape[0], X.shape[0]
    if M * N >= 40_000:
        if scale is None:
            scale = float(np.sqrt(np.mean(np.sum((TY - TY.mean(axis=0)) ** 2, axis=1))))
        if truncation_radius(sigma2) < TRUNCATE_BELOW * scale:
            return e_step_truncated(X, TY, sigma2, w)
    return e_step(X, TY, sigma2, w, chunk_elements)


def initial_sigma2(X: np.ndarray, Y: np.ndarray) -> float:
    """``Σ_mn |x_n - y_m|² / (D M N)`` in O((M + N) D)."""
    (N, D), M = X.shape, Y.shape[0]
    sx, sy = X.sum(axis=0), Y.sum(axis=0)
    total = M * np.sum(X * X) + N * np.sum(Y * Y) - 2.0 * sx @ sy
    return float(total / (D * M * N))
