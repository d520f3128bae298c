"""TypeSelector: the demonstrator's grasp-type choice learned from the latent; save/load; errors."""

import numpy as np
import pytest

from learning.errors import LearningError, NotFittedError
from learning.grasp_types import TypeSelector


def test_a_planted_boundary_is_recovered_and_survives_save_load(tmp_path):
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 2, (60, 2))
    names = np.where(X[:, 0] + 0.5 * X[:, 1] < 0.3, "precision", "power")  # planted boundary
    sel = TypeSelector().fit(X, names)
    test = rng.uniform(-2, 2, (400, 2))
    truth = np.where(test[:, 0] + 0.5 * test[:, 1] < 0.3, "precision", "power")
    far = np.abs(test[:, 0] + 0.5 * test[:, 1] - 0.3) > 0.4  # away from the boundary every point must be right
    got = np.array([sel.predict(x) for x in test])
    assert np.all(got[far] == truth[far]) and np.mean(got == truth) > 0.9
    assert set(got.tolist()) == {"precision", "power"}  # not a constant answer
    again = TypeSelector.load(sel.save(tmp_path / "sel.npz"))
    assert again.classes_ == sel.classes_
    np.testing.assert_allclose(again.predict_proba(test), sel.predict_proba(test), atol=1e-12)


def test_a_type_shown_on_few_small_latents_is_not_outvoted():
    """As the spheres: 3 small-ball demonstrations of one type, 9 of the other, latents on a
    small scale (±0.6): every latent below the smaller group's largest gets its type."""
    small = np.array([-0.55, -0.49, -0.35])
    large = np.array([-0.19, -0.14, -0.01, 0.04, 0.17, 0.18, 0.36, 0.43, 0.58])
    sel = TypeSelector().fit(np.r_[small, large][:, None], ["precision"] * 3 + ["power"] * 9)
    assert all(sel.predict([x]) == "precision" for x in np.linspace(-0.8, -0.35, 10))
    assert all(sel.predict([x]) == "power" for x in np.linspace(-0.19, 0.8, 10))


def test_bad_input_is_refused_with_a_clear_error(tmp_path):
    with pytest.raises(LearningError, match="at least two types"):
        TypeSelector().fit(np.zeros((4, 1)), ["power"] * 4)
    with pytest.raises(LearningError, match="must match"):
        TypeSelector().fit(np.zeros((4, 1)), ["power", "precision"])
    with pytest.raises(NotFittedError):
        TypeSelector().predict([0.0])
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a file of numbers")
    with pytest.raises(LearningError, match="bad.npz"):
        TypeSelector.load(bad)
