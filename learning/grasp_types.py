"""Several ways of grasping one category (the paper: "one object may be grasped several ways").

A ``GraspType`` is one way: its own GPs (``GraspLearner``, shape → synergies) and grasp
frame (``GraspFrame``, the pre-grasp wrist pose), fitted on the demonstrations made that
way, and ``press``: whether the execution moves in from the pre-grasp pose until contact and
presses (a power grasp, the palm on the object) or closes where the demonstrations stood
(a fingertip grasp, which a press would push away).

A ``TypeSelector`` learns which type the demonstrator chose from the shape descriptor: a
logistic regression on the standardised latent ``z = (x - μ) / σ`` (K,) (scikit-learn's
``LogisticRegression``, weak regularisation C = 100: on separable demonstrations the boundary
lies about midway between the types; classes weighted by the inverse of
their frequency so that a type demonstrated on few objects is not outvoted),
``P(type = j | x) ∝ exp(w_jᵀ z + b_j)``; ``predict`` the most probable type's name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sklearn.linear_model import LogisticRegression

from learning.errors import LearningError, NotFittedError
from learning.grasp_frame import GraspFrame
from learning.grasp_learner import GraspLearner


@dataclass
class GraspType:
    """One way of grasping: ``name``, its GPs ``learner``, its ``frame``, ``press`` (see the module docstring)."""

    name: str
    learner: GraspLearner
    frame: GraspFrame
    press: bool = True

    def mean_synergies(self) -> np.ndarray:
        """The mean of this type's training synergies (l,)."""
        return self.learner.S_train_.mean(axis=0)

    def nearest_synergies(self, x) -> np.ndarray:
        """This type's training grasp whose shape descriptor is nearest to ``x`` (latent distance)."""
        d = np.linalg.norm(self.learner.X_train_ - np.asarray(x, float), axis=1)
        return self.learner.S_train_[int(np.argmin(d))].copy()


class TypeSelector:
    """The demonstrator's choice of grasp type from the latent (see the module docstring)."""

    def __init__(self):
        self.model_: LogisticRegression | None = None
        self.mean_ = self.scale_ = None

    def fit(self, X, names) -> "TypeSelector":
        """Fit on latents (n, K) and the type name of each (n,); at least two types."""
        X, names = np.atleast_2d(np.asarray(X, float)), np.asarray(names, dtype=str)
        if len(X) != len(names) or not np.all(np.isfinite(X)):
            raise LearningError(f"TypeSelector.fit: {len(X)} finite latents and {len(names)} type names must match")
        if len(set(names.tolist())) < 2:
            raise LearningError(f"TypeSelector.fit: needs demonstrations of at least two types, got {sorted(set(names))}")
        self.mean_, self.scale_ = X.mean(axis=0), np.where(X.std(axis=0) > 0, X.std(axis=0), 1.0)
        self.model_ = LogisticRegression(C=100.0, class_weight="balanced").fit((X - self.mean_) / self.scale_, names)
        return self

    def _check(self) -> LogisticRegression:
        if self.model_ is None:
            raise NotFittedError("TypeSelector is not fitted; call fit(X, names) first")
        return self.model_

    @property
    def classes_(self) -> list[str]:
        return [str(c) for c in self._check().classes_]

    def predict_proba(self, X) -> np.ndarray:
        """(n, n_types) probabilities, columns in ``classes_`` order."""
        m = self._check()
        return m.predict_proba((np.atleast_2d(np.asarray(X, float)) - self.mean_) / self.scale_)

    def predict(self, x) -> str:
        """The most probable type's name for one latent (K,)."""
        return self.classes_[int(np.argmax(self.predict_proba(x)[0]))]

    def save(self, path) -> Path:
        m, path = self._check(), Path(path)
        np.savez(path, coef=m.coef_, intercept=m.intercept_, classes=np.asarray(m.classes_, dtype=str),
                 mean=self.mean_, scale=self.scale_)
        return path

    @classmethod
    def load(cls, path) -> "TypeSelector":
        try:
            with np.load(path, allow_pickle=False) as f:
                coef, intercept, classes, mean, scale = f["coef"], f["intercept"], f["classes"], f["mean"], f["scale"]
        except (OSError, KeyError, ValueError) as exc:
            raise LearningError(f"{path}: not a grasp-type selector written by TypeSelector.save ({exc})") from exc
        m = LogisticRegression()
        m.coef_, m.intercept_, m.classes_ = coef, intercept, classes
        m.n_features_in_ = coef.shape[1]
        selector = cls()
        selector.model_, selector.mean_, selector.scale_ = m, mean, scale
        return selector
