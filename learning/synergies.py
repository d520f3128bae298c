"""Postural synergies of the SVH (paper Sec. IV): PCA of actuated-channel grasp postures.

With the n demonstrated postures ``Q`` (n, 9) (channel angles [rad]) and their mean ``q̄``,
``A = Q − q̄`` (n, 9), the eigen-decomposition ``AᵀA = V Λ Vᵀ`` and its ``l`` leading
eigenvectors ``L`` (9, l):

* ``s = Lᵀ (q − q̄)``  (Eq. 1, ``transform``),
* ``q = q̄ + L s``     (Eq. 2, ``inverse_transform``); the 11 mimic joints follow from ``q``
  through the SVH couplings (``hardware.svh.coupling_matrix``).

Synergy coordinates are bounded twice: by the box of the demonstrations' ``s``
(``s_min_``, ``s_max_``) and by the channel limits after ``inverse_transform``
(``channel_limits_violation``). Estimator conventions follow scikit-learn.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hardware import svh
from learning.errors import LearningError, NotFittedError


class SynergySpace:
    """PCA synergy space of the SVH's 9 actuated channels.

    Parameters: ``n_components`` l (1…9).
    Fitted: ``mean_`` (9,) [rad], ``components_`` (l, 9) orthonormal rows (``Lᵀ``; sign fixed so
    the largest-magnitude loading is positive), ``explained_variance_`` (l,) (eigenvalues of
    ``AᵀA / (n − 1)``), ``explained_variance_ratio_`` (l,), ``all_explained_variance_ratio_`` (9,)
    (every eigenvalue's share, for scree plots), ``s_min_``/``s_max_`` (l,) the demonstrations'
    box, ``n_samples_``.
    """

    def __init__(self, n_components: int = 3):
        self.n_components = n_components

    def fit(self, Q, y=None) -> "SynergySpace":
        """Fit on postures ``Q`` (n, 9) [rad]; returns self."""
        Q = _check_postures(Q)
        n = Q.shape[0]
        l = int(self.n_components)
        if not 1 <= l <= min(n - 1, svh.N_CHANNELS):
            raise LearningError(f"n_components must be in [1, {min(n - 1, svh.N_CHANNELS)}] for {n} postures, "
                                f"got {self.n_components}; use fewer components or more postures")
        self.mean_ = Q.mean(axis=0)
        A = Q - self.mean_
        eigval, eigvec = np.linalg.eigh(A.T @ A)  # ascending
        order = np.argsort(eigval)[::-1]
        eigval = np.clip(eigval[order], 0.0, None)
        eigvec = eigvec[:, order]
        signs = np.sign(eigvec[np.argmax(np.abs(eigvec), axis=0), np.arange(eigvec.shape[1])])
        eigvec = eigvec * np.where(signs == 0, 1.0, signs)
        total = eigval.sum()
        if total <= 0:
            raise LearningError("the postures do not vary: every row of Q is the same; record different grasps")
        self.components_ = eigvec[:, :l].T.copy()
        self.explained_variance_ = eigval[:l] / (n - 1)
        self.all_explained_variance_ratio_ = eigval / total
        self.explained_variance_ratio_ = self.all_explained_variance_ratio_[:l].copy()
        S = self.transform(Q)
        self.s_min_ = S.min(axis=0)
        self.s_max_ = S.max(axis=0)
        self.n_samples_ = n
        return self

    def transform(self, Q) -> np.ndarray:
        """Synergy coordinates ``S = (Q − q̄) L`` (n, l) of postures (n, 9) (or (l,) of one (9,))."""
        self._check_fitted()
        Q = np.asarray(Q, dtype=float)
        one = Q.ndim == 1
        S = (_check_postures(np.atleast_2d(Q)) - self.mean_) @ self.components_.T
        return S[0] if one else S

    def inverse_transform(self, S) -> np.ndarray:
        """Channel postures ``Q = q̄ + S Lᵀ`` (n, 9) [rad] from synergies (n, l) (or (9,) from (l,))."""
        self._check_fitted()
        S = np.asarray(S, dtype=float)
        one = S.ndim == 1
        S2 = np.atleast_2d(S)
        if S2.shape[1] != self.components_.shape[0] or not np.all(np.isfinite(S2)):
            raise LearningError(f"synergies must be finite with {self.components_.shape[0]} columns, "
                                f"got shape {S.shape}")
        Q = self.mean_ + S2 @ self.components_
        return Q[0] if one else Q

    def joint_positions(self, S) -> np.ndarray:
        """All 20 SVH joint angles (n, 20) [rad] (mimics through the couplings) from synergies (n, l)."""
        return self.inverse_transform(S) @ svh.coupling_matrix().T

    def jacobian(self) -> np.ndarray:
        """``∂q/∂s = L`` (9, l): constant, the synergy space is linear."""
        self._check_fitted()
        return self.components_.T.copy()

    def channel_limits_violation(self, S) -> np.ndarray:
        """How far ``inverse_transform(S)`` lies outside the channel limits [rad], per channel (n, 9); 0 inside."""
        Q = np.atleast_2d(self.inverse_transform(S))
        return np.maximum(svh.CHANNEL_LOWER_RAD - Q, 0.0) + np.maximum(Q - svh.CHANNEL_UPPER_RAD, 0.0)

    def clip_to_box(self, S) -> np.ndarray:
        """Synergies clipped to the demonstrations' box ``[s_min_, s_max_]``."""
        self._check_fitted()
        return np.clip(np.asarray(S, dtype=float), self.s_min_, self.s_max_)

    def reconstruction_error_rad(self, Q) -> float:
        """RMS over postures and channels of ``q − inverse_transform(transform(q))`` [rad]."""
        Q = _check_postures(Q)
        return float(np.sqrt(np.mean((Q - self.inverse_transform(self.transform(Q))) ** 2)))

    def save(self, path) -> Path:
        """Write the fitted space to an ``.npz`` file; returns its path."""
        self._check_fitted()
        path = Path(path)
        np.savez(path, n_components=self.n_components, mean=self.mean_, components=self.components_,
                 explained_variance=self.explained_variance_,
                 all_explained_variance_ratio=self.all_explained_variance_ratio_,
                 s_min=self.s_min_, s_max=self.s_max_, n_samples=self.n_samples_)
        return path

    @classmethod
    def load(cls, path) -> "SynergySpace":
        """Read a space written by ``save``; a missing or foreign file is a ``LearningError``."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                space = cls(int(f["n_components"]))
                space.mean_ = f["mean"].astype(float)
                space.components_ = f["components"].astype(float)
                space.explained_variance_ = f["explained_variance"].astype(float)
                space.all_explained_variance_ratio_ = f["all_explained_variance_ratio"].astype(float)
                space.s_min_ = f["s_min"].astype(float)
                space.s_max_ = f["s_max"].astype(float)
                space.n_samples_ = int(f["n_samples"])
        except (OSError, KeyError, ValueError) as exc:
            raise LearningError(f"{path}: not a synergy space written by SynergySpace.save ({exc})") from exc
        l = space.n_components
        if space.mean_.shape != (svh.N_CHANNELS,) or space.components_.shape != (l, svh.N_CHANNELS):
            raise LearningError(f"{path}: expected mean (9,) and components ({l}, 9), "
                                f"got {space.mean_.shape} and {space.components_.shape}")
        for name in ("mean_", "components_", "s_min_", "s_max_"):
            if not np.all(np.isfinite(getattr(space, name))):
                raise LearningError(f"{path}: {name.rstrip('_')} holds NaN or inf; refit the synergy space")
        space.explained_variance_ratio_ = space.all_explained_variance_ratio_[:l].copy()
        return space

    def _check_fitted(self) -> None:
        if not hasattr(self, "components_"):
            raise NotFittedError("this SynergySpace is not fitted yet: call fit(Q) or SynergySpace.load(path)")


def _check_postures(Q) -> np.ndarray:
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != svh.N_CHANNELS:
        raise LearningError(f"postures must be an (n, {svh.N_CHANNELS}) array of channel angles [rad] "
                            f"in the order {', '.join(svh.CHANNEL_NAMES)}; got shape {Q.shape}")
    if not np.all(np.isfinite(Q)):
        raise LearningError("postures hold NaN or inf; drop those rows before fitting")
    return Q
