"""GraspLearner: one GP per synergy; checked against planted functions and brute-force LOO."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.gaussian_process import GaussianProcessRegressor

from learning.errors import LearningError, NotFittedError
from learning.grasp_learner import GraspLearner


def _data(n=25, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (n, 2))
    S = np.column_stack([np.sin(X[:, 0]) + 0.5 * X[:, 1], 0.3 * X[:, 0] ** 2]) + 0.01 * rng.standard_normal((n, 2))
    return X, S


def test_fits_a_planted_function_and_reports_variance():
    X, S = _data()
    learner = GraspLearner(random_state=0).fit(X, S)
    Xt = np.array([[0.5, -0.3], [-1.0, 1.0]])
    truth = np.column_stack([np.sin(Xt[:, 0]) + 0.5 * Xt[:, 1], 0.3 * Xt[:, 0] ** 2])
    mean, std = learner.predict(Xt, return_std=True)
    assert mean.shape == (2, 2) and np.max(np.abs(mean - truth)) < 0.05
    far_std = learner.predict(np.array([[8.0, 8.0]]), return_std=True)[1]
    assert np.all(far_std > 5 * std.max())  # uncertain away from the data
    assert learner.predict_variance(Xt).shape == (2, 2)
    # a constant learner would not explain the data: the fit is far better than the mean
    assert np.mean((learner.predict(X) - S) ** 2) < 0.01 * np.var(S, axis=0).sum()


def test_loo_residuals_equal_brute_force_refits():
    X, S = _data(12)
    learner = GraspLearner(random_state=1).fit(X, S)
    loo = learner.loo_residuals()
    for j in range(2):
        kernel = learner.gps_[j].kernel_
        for i in (0, 5, 11):
            keep = np.arange(len(X)) != i
            gp = GaussianProcessRegressor(kernel, normalize_y=True, optimizer=None).fit(X[keep], S[keep, j])
            # normalize_y re-standardises without point i, so compare on the kernel's own scale
            brute = S[i, j] - gp.predict(X[i:i + 1])[0]
            assert abs(loo[i, j] - brute) < 0.15 * max(abs(brute), 0.02)
    assert learner.loo_rmse().shape == (2,)


def test_save_load_predicts_the_same(tmp_path):
    X, S = _data()
    learner = GraspLearner(random_state=0).fit(X, S)
    path = learner.save(tmp_path / "g.npz")
    again = GraspLearner.load(path)
    Xt = np.random.default_rng(3).uniform(-2, 2, (5, 2))
    np.testing.assert_allclose(again.predict(Xt), learner.predict(Xt), atol=1e-10)
    np.testing.assert_allclose(again.predict(Xt, return_std=True)[1], learner.predict(Xt, return_std=True)[1],
                               atol=1e-10)


def test_estimator_conventions_and_errors(tmp_path):
    learner = GraspLearner(length_scale=0.5, random_state=4)
    assert clone(learner).get_params()["length_scale"] == 0.5
    with pytest.raises(NotFittedError):
        learner.predict(np.zeros((1, 2)))
    X, S = _data()
    assert learner.fit(X, S) is learner and learner.n_outputs_ == 2 and learner.n_features_in_ == 2
    with pytest.raises(LearningError, match=r"\(n, 2\)"):
        learner.predict(np.zeros((1, 3)))
    with pytest.raises(LearningError, match="one row per descriptor"):
        GraspLearner().fit(X, S[:-1])
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(LearningError, match="bad.npz"):
        GraspLearner.load(tmp_path / "bad.npz")
