"""Coherent Point Drift (Myronenko & Song, PAMI 2010): rigid and non-rigid point set registration.

The moving points ``Y`` (M, D) are the centroids of a Gaussian mixture with one isotropic
variance sigma², plus a uniform outlier component of weight ``w``; the fixed points ``X`` (N, D)
are its data. EM alternates:

* E-step (:mod:`learning.cpd_estep`): posteriors ``P[m, n]``, kept as ``P1 = P 1``, ``Pt1 = Pᵀ 1``
  and ``PX = P X``; dense while σ is large against the cloud, truncated at a few σ through a
  KD-tree once it is small (every dropped term below 1e-10 of its column's largest).
* M-step, rigid: weighted Procrustes, ``T(y) = s R y + t``, ``det R = +1``.
* M-step, non-rigid: ``T(Y) = Y + G W`` with ``G[i, j] = exp(-|y_i - y_j|² / 2β²)`` and
  ``(G + λσ² d(P1)⁻¹) W = d(P1)⁻¹ PX - Y``, solved in the symmetric positive definite form
  ``(d(√P1) G d(√P1) + λσ² I) U = d(√P1)⁻¹ (PX - d(P1) Y)``, ``W = d(√P1) U``, with G exact
  (Cholesky), truncated (sparse LU) or low rank (Woodbury); :mod:`learning.cpd_kernel` picks the
  form from β and M (``kernel="auto"``).
* σ² from the weighted residual; stop when the negative log-likelihood changes by less than
  ``tolerance`` (relative), when σ² reaches ``sigma2_min`` or after ``max_iterations``.

Both sets are first mapped by the same similarity ``p -> (p - m) / k`` (``normalize="moving"``:
``m``, ``k`` = mean and RMS radius of ``Y``; ``"joint"``: of both sets together; ``"none"``), so
``beta`` is relative to the size of the moving set and the fitted transform is returned in input
units: rigid ``X ≈ s Y Rᵀ + t``; non-rigid ``T(Y) = Y + G W`` with ``W = k W_normalised`` and the
same ``G`` (its kernel width in input units is ``beta_eff = k β``). ``T.apply(Z)`` evaluates the
same field anywhere, and ``T.apply(Y)`` equals the fitted points in every kernel form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from learning.cpd_estep import Posteriors, e_step, e_step_auto, e_step_truncated, initial_sigma2  # noqa: F401
from learning.cpd_kernel import (KERNEL_MODES, choose_kernel, gaussian_kernel, squared_distances,  # noqa: F401
                                 top_eigenpairs, truncated_kernel)
from learning.errors import LearningError, PointCloudError

NORMALIZE_MODES = ("moving", "joint", "none")


def as_points(points, name: str = "points", dims: int | None = None, min_points: int = 1) -> np.ndarray:
    """``points`` as a finite float64 (n, D) array; ``PointCloudError`` saying what is wrong otherwise."""
    try:
        a = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PointCloudError(f"{name}: expected an (n, D) array of numbers, got {type(points).__name__}: {exc}") from None
    if a.ndim != 2:
        raise PointCloudError(f"{name}: expected an (n, D) array of points, got shape {a.shape}; "
                              "pass one point per row (e.g. points.reshape(-1, 3))")
    if dims is not None and a.shape[1] != dims:
        raise PointCloudError(f"{name}: expected {dims} coordinates per point, got shape {a.shape}")
    if a.shape[1] == 0:
        raise PointCloudError(f"{name}: points have 0 coordinates (shape {a.shape})")
    if a.shape[0] < min_points:
        raise PointCloudError(f"{name}: expected at least {min_points} point(s), got {a.shape[0]} (empty cloud?)")
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise PointCloudError(f"{name}: {int(bad.sum())} of {a.shape[0]} points have NaN/inf coordinates "
                              f"(first at row {int(np.flatnonzero(bad)[0])}); remove them before registering")
    return a


@dataclass(frozen=True)
class RigidTransform:
    """``T(y) = s R y + t``: ``R`` (D, D) rotation, ``t`` (D,), ``s`` scale; fit diagnostics."""

    R: np.ndarray
    t: np.ndarray
    s: float
    sigma2: float
    iterations: int
    converged: bool

    def apply(self, Y) -> np.ndarray:
        """Transformed points (n, D)."""
        return self.s * as_points(Y, "Y", self.R.shape[0]) @ self.R.T + self.t


@dataclass(frozen=True)
class NonRigidTransform:
    """``T(Y) = Y + G W`` for the registered moving set ``Y`` (M, D): ``W`` (M, D) in input units,
    ``G`` (M, M) the kernel of the fit (dense; scipy.sparse for ``kernel="sparse"``; for
    ``"low_rank"`` dense too, with ``W`` in the span of its top eigenvectors), ``beta_eff`` the kernel width in input units,
    ``kernel`` the form used and ``cutoff`` the truncation distance in input units (sparse form);
    fit diagnostics."""

    Y: np.ndarray
    W: np.ndarray
    G: object
    beta_eff: float
    sigma2: float
    iterations: int
    converged: bool
    kernel: str = "exact"
    cutoff: float | None = None

    def field_kernel(self, Z) -> np.ndarray:
        """(n, M) kernel between points ``Z`` and ``Y`` as the fit used it (truncated in the sparse form)."""
        Z = as_points(Z, "Z", self.Y.shape[1])
        if self.cutoff is not None:
            return truncated_kernel(Z, self.Y, self.beta_eff, self.cutoff).toarray()
        return gaussian_kernel(Z, self.Y, self.beta_eff)

    def apply(self, Z) -> np.ndarray:
        """Displace other points (n, D) by the same field: ``z + Σ_m g(z, y_m) W_m``."""
        Z = as_points(Z, "Z", self.Y.shape[1])
        if self.cutoff is not None:
            return Z + truncated_kernel(Z, self.Y, self.beta_eff, self.cutoff) @ self.W
        return Z + gaussian_kernel(Z, self.Y, self.beta_eff) @ self.W


class _CPDBase:
    """Shared parameters, validation, normalisation and EM loop of the CPD variants."""

    def __init__(self, w: float, tolerance: float, max_iterations: int, normalize: str, sigma2_min: float,
                 chunk_elements: int, blas_threads: int | None):
        if not 0.0 <= w < 1.0:
            raise LearningError(f"outlier weight w must be in [0, 1), got {w}")
        if tolerance < 0 or max_iterations < 1:
            raise LearningError(f"need tolerance >= 0 and max_iterations >= 1, got {tolerance}, {max_iterations}")
        if normalize not in NORMALIZE_MODES:
            raise LearningError(f"normalize must be one of {NORMALIZE_MODES}, got {normalize!r}")
        self.w, self.tolerance, self.max_iterations = float(w), float(tolerance), int(max_iterations)
        self.normalize, self.sigma2_min, self.chunk_elements = normalize, float(sigma2_min), int(chunk_elements)
        self.blas_threads = blas_threads

    def register(self, X, Y):
        """Register the moving set ``Y`` (M, D) to the fixed set ``X`` (N, D); returns (T(Y) (M, D), transform).

        BLAS runs on ``blas_threads`` threads meanwhile (default 1: multi-threaded OpenBLAS busy-waits
        and gets several times slower on a loaded machine; ``None`` leaves the BLAS setting alone).
        """
        if self.blas_threads is None:
            return self._register(X, Y)
        with threadpool_limits(limits=self.blas_threads, user_api="blas"):
            return self._register(X, Y)

    def _prepare(self, X, Y) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        X = as_points(X, "X (fixed set)")
        Y = as_points(Y, "Y (moving set)", dims=X.shape[1])
        if self.normalize == "none":
            return X, Y, np.zeros(X.shape[1]), 1.0
        ref = Y if self.normalize == "moving" else np.vstack([X, Y])
        m = ref.mean(axis=0)
        k = float(np.sqrt(np.mean(np.sum((ref - m) ** 2, axis=1))))
        if not k > 1e-12 * max(1.0, float(np.abs(ref).max())):
            raise PointCloudError(f"{'Y (moving set)' if self.normalize == 'moving' else 'X and Y'} are degenerate: "
                                  "all points coincide, so there is no scale to normalise by; pass distinct points")
        return (X - m) / k, (Y - m) / k, m, k

    def _run(self, X, Y, sigma2):
        """EM loop on normalised sets; ``_m_step`` updates the transform state and returns (TY, sigma2)."""
        N, D = X.shape
        TY, q_prev, converged, it = Y, None, False, 0
        for it in range(1, self.max_iterations + 1):
            post = e_step_auto(X, TY, sigma2, self.w, self.chunk_elements)
            if post.Np <= 1e-300:
                raise LearningError("CPD: every fixed point was classified as an outlier (Σ P = 0); "
                                    "lower w or bring the sets closer before registering")
            q = -post.log_sum + 0.5 * N * D * math.log(sigma2) + self._penalty()
            if q_prev is not None and abs(q - q_prev) <= self.tolerance * abs(q):
                converged = True
                break
            q_prev = q
            TY, sigma2 = self._m_step(X, Y, post, sigma2)
            if sigma2 <= self.sigma2_min:
                sigma2, converged = self.sigma2_min, True
                break
        self.n_iter_, self.sigma2_, self.converged_ = it, sigma2, converged
        return TY, sigma2, it, converged

    def _penalty(self) -> float:
        return 0.0


class RigidCPD(_CPDBase):
    """Rigid CPD: ``X ≈ s R Y + t``; ``scale=False`` keeps ``s = 1``.

    >>> TY, T = RigidCPD().register(X, Y)   # T.R (D, D), T.t (D,), T.s; TY == T.apply(Y)
    """

    def __init__(self, scale: bool = True, w: float = 0.0, tolerance: float = 1e-8, max_iterations: int = 200,
                 normalize: str = "moving", sigma2_min: float = 1e-14, chunk_elements: int = 1 << 17,
                 blas_threads: int | None = 1):
        super().__init__(w, tolerance, max_iterations, normalize, sigma2_min, chunk_elements, blas_threads)
        self.scale = bool(scale)

    def _register(self, X, Y) -> tuple[np.ndarray, RigidTransform]:
        Xn, Yn, m, k = self._prepare(X, Y)
        D = Xn.shape[1]
        self._R, self._t, self._s = np.eye(D), np.zeros(D), 1.0
        TY, sigma2, it, conv = self._run(Xn, Yn, initial_sigma2(Xn, Yn))
        R, s = self._R, self._s
        t = m + k * self._t - s * R @ m
        T = RigidTransform(R, t, s, sigma2 * k * k, it, conv)
        return T.apply(Y), T

    def _m_step(self, X, Y, post: Posteriors, sigma2):
        Np, D = post.Np, X.shape[1]
        mu_x = X.T @ post.Pt1 / Np
        mu_y = Y.T @ post.P1 / Np
        A = post.PX.T @ Y - Np * np.outer(mu_x, mu_y)  # Σ P (x - μx)(y - μy)ᵀ
        U, _, Vt = np.linalg.svd(A)
        C = np.eye(D)
        C[-1, -1] = np.sign(np.linalg.det(U @ Vt)) or 1.0
        R = U @ C @ Vt
        tr_AR = float(np.sum(A * R))
        xPx = float(post.Pt1 @ np.sum(X * X, axis=1) - Np * mu_x @ mu_x)
        yPy = float(post.P1 @ np.sum(Y * Y, axis=1) - Np * mu_y @ mu_y)
        if self.scale:
            s = tr_AR / yPy
            sigma2 = (xPx - s * tr_AR) / (Np * D)
        else:
            s = 1.0
            sigma2 = (xPx - 2 * tr_AR + yPy) / (Np * D)
        t = mu_x - s * R @ mu_y
        self._R, self._t, self._s = R, t, s
        return s * Y @ R.T + t, max(sigma2, 0.0)


class NonRigidCPD(_CPDBase):
    """Non-rigid CPD with a Gaussian motion-coherence prior: ``T(Y) = Y + G W``.

    ``beta`` is the kernel width and ``lam`` (λ) the smoothness weight, both in normalised units.
    ``kernel``: ``"auto"`` (default: truncated and sparse for narrow kernels, low rank with k from
    the spectrum for wide ones, exact otherwise), ``"exact"``, ``"sparse"`` or ``"low_rank"``;
    ``low_rank=k`` fixes the number of eigenpairs (the paper's fast variant).

    >>> TY, T = NonRigidCPD(beta=2.0, lam=2.0).register(X, Y)   # TY == Y + T.G @ T.W == T.apply(Y)
    """

    def __init__(self, beta: float = 2.0, lam: float = 2.0, w: float = 0.0, tolerance: float = 1e-5,
                 max_iterations: int = 150, low_rank: int | None = None, normalize: str = "moving",
                 sigma2_min: float = 1e-10, chunk_elements: int = 1 << 17, blas_threads: int | None = 1,
                 kernel: str = "auto"):
        super().__init__(w, tolerance, max_iterations, normalize, sigma2_min, chunk_elements, blas_threads)
        if beta <= 0 or lam <= 0:
            raise LearningError(f"beta and lam must be positive, got beta={beta}, lam={lam}")
        if low_rank is not None and low_rank < 1:
            raise LearningError(f"low_rank must be a positive number of eigenpairs or None, got {low_rank}")
        if kernel not in KERNEL_MODES:
            raise LearningError(f"kernel must be one of {KERNEL_MODES}, got {kernel!r}")
        self.beta, self.lam, self.low_rank, self.kernel = float(beta), float(lam), low_rank, kernel

    def _register(self, X, Y) -> tuple[np.ndarray, NonRigidTransform]:
        Xn, Yn, m, k = self._prepare(X, Y)
        M, D = Yn.shape
        self._K = choose_kernel(Yn, self.beta, self.kernel, self.low_rank)
        self._W, self._GW = np.zeros((M, D)), np.zeros((M, D))
        TYn, sigma2, it, conv = self._run(Xn, Yn, initial_sigma2(Xn, Yn))
        cutoff = getattr(self._K, "cutoff", None)
        T = NonRigidTransform(np.asarray(Y, dtype=float), k * self._W, self._K.G,
                              k * self.beta, sigma2 * k * k, it, conv, self._K.mode,
                              None if cutoff is None else k * cutoff)
        self.kernel_ = self._K.mode
        return TYn * k + m, T

    def _penalty(self) -> float:
        return 0.5 * self.lam * float(np.sum(self._W * self._GW))

    def _m_step(self, X, Y, post: Posteriors, sigma2):
        sq = np.sqrt(post.P1)
        safe = sq > 0
        rhs = np.zeros_like(post.PX)
        rhs[safe] = (post.PX[safe] - post.P1[safe, None] * Y[safe]) / sq[safe, None]
        W = self._K.coefficients(sq[:, None] * self._K.solve(sq, self.lam * sigma2, rhs))
        GW = self._K.matvec(W)
        self._W, self._GW = W, GW
        TY = Y + GW
        D = X.shape[1]
        sigma2 = (post.Pt1 @ np.sum(X * X, axis=1) - 2 * np.sum(post.PX * TY)
                  + post.P1 @ np.sum(TY * TY, axis=1)) / (post.Np * D)
        return TY, max(float(sigma2), 0.0)
