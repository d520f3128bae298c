"""The grasp learner (paper Sec. VI): one Gaussian process per synergy, shape → grasp.

Inputs are shape descriptors ``X`` (n, K) (latent coordinates of the category's shape
space), outputs synergy values ``S`` (n, l). Synergy ``j`` gets its own
``sklearn.gaussian_process.GaussianProcessRegressor`` with the kernel

    k(x, x') = c² exp(-|x - x'|² / 2ℓ²) + σ_n² δ(x, x')      (ConstantKernel · RBF + WhiteKernel)

on standardised targets (``normalize_y``); c, ℓ, σ_n maximise the log marginal likelihood
(L-BFGS-B, ``n_restarts_optimizer`` random restarts from ``random_state``). An object grasped
several ways gives several rows with the same ``x``: the white noise absorbs their spread,
so each shape maps to a Gaussian of synergy values (the paper's assumption).

Prediction: the posterior mean (the grasp) and variance per synergy. Leave-one-out errors
use the closed form for a GP with fixed hyper-parameters (Rasmussen & Williams Eq. 5.12):
``y_i - μ_{-i} = [K⁻¹ y]_i / [K⁻¹]_ii``, with ``K`` the kernel matrix including the noise.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from learning.errors import LearningError, NotFittedError


class GraspLearner(RegressorMixin, BaseEstimator):
    """GPs from shape descriptors (n, K) to synergies (n, l); scikit-learn estimator.

    Parameters: ``length_scale`` initial ℓ (in latent units; 1.0), ``length_scale_bounds``
    ((1e-3, 1e3)), ``noise_level`` initial σ_n² (on standardised targets; 0.1),
    ``noise_level_bounds`` ((1e-6, 1.0)), ``n_restarts_optimizer`` (3), ``random_state`` (0).
    Fitted: ``gps_`` (one per synergy), ``X_train_`` (n, K), ``S_train_`` (n, l),
    ``n_features_in_`` K, ``n_outputs_`` l.
    """

    def __init__(self, length_scale: float = 1.0, length_scale_bounds=(1e-3, 1e3), noise_level: float = 0.1,
                 noise_level_bounds=(1e-6, 1.0), n_restarts_optimizer: int = 3, random_state=0):
        self.length_scale = length_scale
        self.length_scale_bounds = length_scale_bounds
        self.noise_level = noise_level
        self.noise_level_bounds = noise_level_bounds
        self.n_restarts_optimizer = n_restarts_optimizer
        self.random_state = random_state

    def _kernel(self):
        return (ConstantKernel(1.0, (1e-3, 1e3)) * RBF(self.length_scale, self.length_scale_bounds)
                + WhiteKernel(self.noise_level, self.noise_level_bounds))

    def fit(self, X, S) -> "GraspLearner":
        """Fit one GP per column of ``S`` (n, l) on descriptors ``X`` (n, K); returns self."""
        X, S = _check_X(X), np.asarray(S, dtype=float)
        if S.ndim == 1:
            S = S[:, None]
        if S.shape[0] != X.shape[0] or not np.all(np.isfinite(S)):
            raise LearningError(f"synergies must be finite with one row per descriptor: X {X.shape}, S {S.shape}")
        if X.shape[0] < 2:
            raise LearningError(f"a grasp learner needs at least 2 grasps, got {X.shape[0]}")
        rng = np.random.RandomState(self.random_state if isinstance(self.random_state, int) else None)
        self.gps_ = []
        for j in range(S.shape[1]):
            gp = GaussianProcessRegressor(self._kernel(), normalize_y=True,
                                          n_restarts_optimizer=self.n_restarts_optimizer,
                                          random_state=rng.randint(2**31 - 1))
            self.gps_.append(gp.fit(X, S[:, j]))
        self.X_train_, self.S_train_ = X.copy(), S.copy()
        self.n_features_in_, self.n_outputs_ = X.shape[1], S.shape[1]
        return self

    def predict(self, X, return_std: bool = False):
        """Mean synergies (n, l) for descriptors (n, K) (and their standard deviations (n, l))."""
        self._check_fitted()
        X = _check_X(X, self.n_features_in_)
        out = [gp.predict(X, return_std=True) for gp in self.gps_]
        mean = np.column_stack([m for m, _ in out])
        if return_std:
            return mean, np.column_stack([s for _, s in out])
        return mean

    def predict_variance(self, X) -> np.ndarray:
        """Posterior variances (n, l) of the synergies."""
        return self.predict(X, return_std=True)[1] ** 2

    def loo_residuals(self) -> np.ndarray:
        """Leave-one-out residuals ``s_i - μ_{-i}(x_i)`` (n, l) with the fitted hyper-parameters."""
        self._check_fitted()
        res = []
        for j, gp in enumerate(self.gps_):
            K = gp.kernel_(self.X_train_)  # includes the white noise on the diagonal
            Kinv = np.linalg.inv(K)
            y = (self.S_train_[:, j] - gp._y_train_mean) / gp._y_train_std
            res.append((Kinv @ y) / np.diag(Kinv) * gp._y_train_std)
        return np.column_stack(res)

    def loo_rmse(self) -> np.ndarray:
        """Leave-one-out RMS error per synergy (l,)."""
        return np.sqrt(np.mean(self.loo_residuals() ** 2, axis=0))

    def kernels(self) -> list[str]:
        """The fitted kernels, one string per synergy (for reports)."""
        self._check_fitted()
        return [str(gp.kernel_) for gp in self.gps_]

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Training data and fitted hyper-parameters (log θ per GP) to one ``.npz``."""
        self._check_fitted()
        path = Path(path)
        theta = np.stack([gp.kernel_.theta for gp in self.gps_])
        np.savez(path, X=self.X_train_, S=self.S_train_, theta=theta,
                 params=np.array(json.dumps(self.get_params())))
        return path

    @classmethod
    def load(cls, path) -> "GraspLearner":
        """A learner from :meth:`save`: the GPs refit on the stored data with the stored
        hyper-parameters, without optimising (so predictions equal the saved model's)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                X, S, theta = f["X"], f["S"], f["theta"]
                params = json.loads(str(f["params"]))
        except (OSError, KeyError, ValueError) as exc:
            raise LearningError(f"{path}: not a grasp learner written by GraspLearner.save ({exc})") from exc
        params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
        learner = cls(**params)
        if theta.shape != (S.shape[1], len(learner._kernel().theta)) or X.shape[0] != S.shape[0]:
            raise LearningError(f"{path}: inconsistent arrays X {X.shape}, S {S.shape}, theta {theta.shape}")
        learner.gps_ = []
        for j in range(S.shape[1]):
            kernel = learner._kernel().clone_with_theta(theta[j])
            learner.gps_.append(GaussianProcessRegressor(kernel, normalize_y=True, optimizer=None).fit(X, S[:, j]))
        learner.X_train_, learner.S_train_ = X.astype(float), S.astype(float)
        learner.n_features_in_, learner.n_outputs_ = X.shape[1], S.shape[1]
        return learner

    def _check_fitted(self) -> None:
        if not hasattr(self, "gps_"):
            raise NotFittedError("this GraspLearner is not fitted yet: call fit(X, S) or GraspLearner.load(path)")


def _check_X(X, n_features: int | None = None) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[None, :] if n_features is not None and X.shape[0] == n_features else X[:, None]
    if X.ndim != 2 or not np.all(np.isfinite(X)) or (n_features is not None and X.shape[1] != n_features):
        want = f"(n, {n_features})" if n_features is not None else "(n, K)"
        raise LearningError(f"shape descriptors must be a finite {want} array, got shape {np.shape(X)}")
    return X
