"""The motion-coherence kernel of non-rigid CPD, ``G[i, j] = exp(-|y_i - y_j|² / 2β²)``, in three forms.

The M-step solves ``(d(√P1) G d(√P1) + c I) U = r`` (symmetric positive definite, ``c = λσ²``) and
the fitted field displaces any point ``z`` by ``Σ_m g(z, y_m) W_m``. Each form gives both, so that the
field evaluated on the moving set equals the fitted points in every mode:

* :class:`ExactKernel`: dense G, Cholesky per M-step, O(M³);
* :class:`SparseKernel`: G truncated at ``|y_i - y_j| > cutoff = β √(2 ln 1/ε)`` (entries below ε);
  sparse, and the M-step is a sparse LU (SuperLU, symmetric ordering); O(nnz + fill) per M-step.
  The field uses the same truncation;
* :class:`LowRankKernel`: the top-k eigenpairs ``G ≈ Q Λ Qᵀ``, Woodbury identity, O(M k²) per M-step.
  The coefficients are projected on the span of Q, ``W' = Q Qᵀ W``, and the field is the exact
  kernel on them (the Nyström extension of the low-rank field): ``G W' = Q Λ Qᵀ W`` for exact
  eigenpairs (:func:`top_eigenpairs` iterates until their residuals are below 1e-10 λ_max), and
  ``T(Y) = Y + G W'`` exactly in any case.

:func:`choose_kernel` picks one: sparse when the truncated kernel keeps under 5 % of the entries,
low rank (k from the spectrum: every eigenvalue above ``rank_tol`` λ_max) when that needs at most
M/4 pairs (from 1,000 points on), exact otherwise.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg
from scipy.spatial import cKDTree

from learning.errors import LearningError

KERNEL_MODES = ("auto", "exact", "sparse", "low_rank")
#: kernel entries below this are dropped by the sparse form
KERNEL_EPS = 1e-10
#: the sparse form is used below this fraction of non-zero entries
SPARSE_BELOW = 0.05
#: automatic low rank keeps every eigenvalue above RANK_TOL × the largest
RANK_TOL = 1e-10


def squared_distances(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(len A, len B) matrix ``|a_i - b_j|²`` through one matrix product (clipped at 0)."""
    d2 = A @ B.T
    d2 *= -2.0
    d2 += np.einsum("ij,ij->i", A, A)[:, None]
    d2 += np.einsum("ij,ij->i", B, B)[None, :]
    return np.maximum(d2, 0.0, out=d2)


def gaussian_kernel(A: np.ndarray, B: np.ndarray, beta: float) -> np.ndarray:
    """(len A, len B) matrix ``exp(-|a_i - b_j|² / 2β²)``."""
    d2 = squared_distances(A, B)
    d2 *= -0.5 / beta**2
    return np.exp(d2, out=d2)


def kernel_cutoff(beta: float, eps: float = KERNEL_EPS) -> float:
    """Distance at which the Gaussian kernel falls to ``eps``: β √(2 ln 1/ε)."""
    return beta * math.sqrt(2.0 * math.log(1.0 / eps))


def truncated_kernel(A: np.ndarray, B: np.ndarray, beta: float, cutoff: float) -> scipy.sparse.csr_matrix:
    """(len A, len B) sparse ``exp(-|a_i - b_j|² / 2β²)`` where ``|a_i - b_j| ≤ cutoff``, else 0."""
    pairs = cKDTree(B).sparse_distance_matrix(cKDTree(A), cutoff, output_type="ndarray")
    d = pairs["v"]
    vals = np.exp(-0.5 * d * d / beta**2)
    return scipy.sparse.csr_matrix((vals, (pairs["j"], pairs["i"])), shape=(len(A), len(B)))


class ExactKernel:
    """Dense G (M, M)."""

    mode = "exact"

    def __init__(self, Y: np.ndarray, beta: float, G: np.ndarray | None = None):
        self.G = gaussian_kernel(Y, Y, beta) if G is None else G

    def solve(self, sq: np.ndarray, c: float, rhs: np.ndarray) -> np.ndarray:
        S = self.G * np.outer(sq, sq)
        S.flat[:: S.shape[0] + 1] += c
        return scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, lower=True, overwrite_a=True, check_finite=False),
                                      rhs, check_finite=False)

    def matvec(self, W: np.ndarray) -> np.ndarray:
        return self.G @ W

    def coefficients(self, W: np.ndarray) -> np.ndarray:
        """The field's coefficients for the M-step's solution W (the identity but for low rank)."""
        return W


class SparseKernel(ExactKernel):
    """G truncated at ``cutoff`` (scipy.sparse CSR)."""

    mode = "sparse"

    def __init__(self, Y: np.ndarray, beta: float, cutoff: float, G=None):
        self.cutoff = cutoff
        self.G = truncated_kernel(Y, Y, beta, cutoff) if G is None else G

    def solve(self, sq: np.ndarray, c: float, rhs: np.ndarray) -> np.ndarray:
        """Block conjugate gradients (Jacobi preconditioner), warm-started from the last solution, to
        a relative residual of ``CG_RTOL``. Once CG needs over ``CG_MAX_ITERATIONS`` (σ² only falls,
        so the system only gets worse conditioned), this and every later M-step factorise instead:
        dense Cholesky up to 4,000 points, sparse LU beyond."""
        D = scipy.sparse.diags(sq)
        S = (D @ self.G @ D + c * scipy.sparse.identity(len(sq))).tocsr()
        x0 = getattr(self, "_last", None)
        U = None
        if not getattr(self, "cg_failed", False):
            U = block_cg(S, rhs, 1.0 / S.diagonal(), x0 if x0 is not None and x0.shape == rhs.shape else None)
            self.cg_failed = U is None
        if U is None and len(sq) <= 4000:
            U = scipy.linalg.cho_solve(scipy.linalg.cho_factor(S.toarray(), lower=True, overwrite_a=True,
                                                               check_finite=False), rhs, check_finite=False)
        elif U is None:
            U = scipy.sparse.linalg.splu(S.tocsc(), permc_spec="MMD_AT_PLUS_A").solve(rhs)
        self._last = U
        return U


CG_RTOL = 1e-8
CG_MAX_ITERATIONS = 150


def block_cg(S, B: np.ndarray, dinv: np.ndarray, X0: np.ndarray | None = None, rtol: float = CG_RTOL,
             max_iterations: int = CG_MAX_ITERATIONS) -> np.ndarray | None:
    """Solve ``S X = B`` (S SPD, B (M, k)) by preconditioned CG, one recurrence per column run side by
    side (one sparse product per step); None if a column misses ``|r| ≤ rtol |b|`` in time."""
    X = np.zeros_like(B) if X0 is None else X0.copy()
    R = B - S @ X
    Z = dinv[:, None] * R
    P = Z.copy()
    rz = np.einsum("ij,ij->j", R, Z)
    target = rtol * np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    for _ in range(max_iterations):
        if np.all(np.linalg.norm(R, axis=0) <= target):
            return X
        SP = S @ P
        alpha = rz / np.maximum(np.einsum("ij,ij->j", P, SP), 1e-300)
        X += alpha * P
        R -= alpha * SP
        Z = dinv[:, None] * R
        rz_new = np.einsum("ij,ij->j", R, Z)
        P = Z + (rz_new / np.maximum(rz, 1e-300)) * P
        rz = rz_new
    return X if np.all(np.linalg.norm(R, axis=0) <= target) else None


class LowRankKernel(ExactKernel):
    """The M-step through the top ``k`` eigenpairs ``G ≈ Q Λ Qᵀ`` (``k=None``: every eigenvalue above
    RANK_TOL λ_max); the coefficients are kept in the span of Q and the field is the exact kernel on
    them (``G`` stays the dense kernel), so ``T(Y) = Y + G W`` holds exactly and equals the low-rank
    ``Y + Q Λ Qᵀ W`` up to the eigenpairs' residuals."""

    mode = "low_rank"

    def __init__(self, Y: np.ndarray, beta: float, k: int | None, G: np.ndarray | None = None):
        super().__init__(Y, beta, G)
        self.lam, self.Q = top_eigenpairs(self.G, k) if k is not None else automatic_eigenpairs(self.G)

    def solve(self, sq: np.ndarray, c: float, rhs: np.ndarray) -> np.ndarray:
        """(c I + Z Zᵀ)⁻¹ r = (r - Z (c I + Zᵀ Z)⁻¹ Zᵀ r) / c with Z = d(√P1) Q Λ^½."""
        Z = (sq[:, None] * self.Q) * np.sqrt(self.lam)
        small = Z.T @ Z
        small.flat[:: small.shape[0] + 1] += c
        return (rhs - Z @ scipy.linalg.cho_solve(scipy.linalg.cho_factor(small, check_finite=False), Z.T @ rhs)) / c

    def coefficients(self, W: np.ndarray) -> np.ndarray:
        """W projected on the span of Q: ``Q Qᵀ W``."""
        return self.Q @ (self.Q.T @ W)

    @property
    def rank(self) -> int:
        return len(self.lam)


def choose_kernel(Y: np.ndarray, beta: float, mode: str = "auto", low_rank: int | None = None):
    """The kernel form for the moving set ``Y`` (M, D) (see the module docstring)."""
    if mode not in KERNEL_MODES:
        raise LearningError(f"kernel must be one of {KERNEL_MODES}, got {mode!r}")
    M = len(Y)
    if low_rank is not None and mode in ("auto", "low_rank"):
        return LowRankKernel(Y, beta, min(int(low_rank), M)) if low_rank < M else ExactKernel(Y, beta)
    if mode == "exact" or (mode == "auto" and M < 300):
        return ExactKernel(Y, beta)
    cutoff = kernel_cutoff(beta)
    if mode == "sparse":
        return SparseKernel(Y, beta, cutoff)
    if mode == "auto":
        tree = cKDTree(Y)
        if tree.count_neighbors(tree, cutoff) < SPARSE_BELOW * M * M:
            return SparseKernel(Y, beta, cutoff)
    G = gaussian_kernel(Y, Y, beta)
    if mode == "low_rank":
        return LowRankKernel(Y, beta, None, G)
    if M < 1000:  # auto: below 1,000 points a Cholesky per M-step costs less than finding the spectrum
        return ExactKernel(Y, beta, G)
    lr = LowRankKernel(Y, beta, None, G)  # auto: low rank if the spectrum decays fast enough
    return lr if lr.rank <= M // 4 else ExactKernel(Y, beta, G)


def top_eigenpairs(G: np.ndarray, k: int, tol: float = 1e-10, max_iterations: int = 20
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Largest ``k`` eigenvalues (k,) and eigenvectors (M, k) of the symmetric PSD kernel ``G``.

    Randomised subspace iteration (Halko, Martinsson & Tropp 2011; fixed seed) on ``b = k + p``
    vectors, ``p = max(10, k/2)``, until every residual ``|G v - λ v|`` is below ``tol`` λ_max. The
    error shrinks by about ``λ_b / λ_k`` per iteration; a narrow kernel (slowly decaying spectrum)
    whose ratio would need more than ``max_iterations`` goes to the dense ``eigh`` at once.
    """
    M = G.shape[0]
    if k >= M // 3:
        return _dense_top(G, k)
    b = min(M, k + max(10, k // 2))
    Q = np.linalg.qr(G @ np.random.default_rng(0).standard_normal((M, b)))[0]
    for it in range(max_iterations):
        GQ = G @ Q
        vals, V = np.linalg.eigh(Q.T @ GQ)
        order = np.argsort(vals)[::-1]
        top = order[:k]
        vecs, GV = Q @ V[:, top], GQ @ V[:, top]
        residual = np.linalg.norm(GV - vecs * vals[top], axis=0).max()
        lam_max = max(vals[top[0]], 1e-300)
        if residual <= tol * lam_max:
            return np.clip(vals[top], 0.0, None), vecs
        ratio = max(vals[order[-1]], 0.0) / max(vals[top[-1]], 1e-300)
        if it == 1 and ratio > 0 and math.log(tol * lam_max / residual) / math.log(ratio) > max_iterations - it:
            break  # too slow a decay for subspace iteration
        Q = np.linalg.qr(GQ)[0]
    return _dense_top(G, k)


def automatic_eigenpairs(G: np.ndarray, rank_tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every eigenpair with λ ≥ ``rank_tol`` (default RANK_TOL) λ_max, by doubling k from 32 (dense
    ``eigh`` past M/4)."""
    rank_tol = RANK_TOL if rank_tol is None else rank_tol
    M = G.shape[0]
    k = min(32, M)
    while k < M // 4:
        lam, Q = top_eigenpairs(G, k)
        if lam[-1] < rank_tol * lam[0]:
            keep = int(np.sum(lam >= rank_tol * lam[0]))
            return lam[:keep], Q[:, :keep]
        k *= 2
    lam, Q = _dense_top(G, M)
    keep = int(np.sum(lam >= rank_tol * lam[0]))
    return lam[:keep], Q[:, :keep]


def _dense_top(G: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    vals, vecs = np.linalg.eigh(G)
    return np.clip(vals[::-1][:k], 0.0, None), vecs[:, ::-1][:, :k]
