"""SynergySpace against scikit-learn's PCA (an independent implementation) and its own contract."""

import numpy as np
import pytest
from sklearn.decomposition import PCA

from hardware import svh
from learning.errors import LearningError, NotFittedError
from learning.synergies import SynergySpace


def _postures(n=31, seed=0):
    """Correlated postures inside the channel limits (3 latent factors plus noise)."""
    rng = np.random.default_rng(seed)
    basis = rng.standard_normal((3, svh.N_CHANNELS)) * np.array([0.4, 0.2, 0.1])[:, None]
    z = rng.standard_normal((n, 3))
    q = 0.5 * svh.CHANNEL_UPPER_RAD + z @ basis + 0.01 * rng.standard_normal((n, svh.N_CHANNELS))
    return np.clip(q, 0.0, svh.CHANNEL_UPPER_RAD)


@pytest.mark.parametrize("l", [1, 2, 3, 5, 9])
def test_equals_sklearn_pca(l):
    Q = _postures()
    ours = SynergySpace(n_components=l).fit(Q)
    ref = PCA(n_components=l, svd_solver="full").fit(Q)
    np.testing.assert_allclose(ours.mean_, ref.mean_, atol=1e-12)
    np.testing.assert_allclose(ours.explained_variance_, ref.explained_variance_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ours.explained_variance_ratio_, ref.explained_variance_ratio_, atol=1e-9)
    # same subspace: the projectors agree
    P_ours = ours.components_.T @ ours.components_
    P_ref = ref.components_.T @ ref.components_
    np.testing.assert_allclose(P_ours, P_ref, atol=1e-9)
    # round trip q -> s -> q equals sklearn's
    np.testing.assert_allclose(ours.inverse_transform(ours.transform(Q)),
                               ref.inverse_transform(ref.transform(Q)), atol=1e-9)
    # coordinates equal up to each component's sign
    signs = np.sign(np.sum(ours.components_ * ref.components_, axis=1))
    np.testing.assert_allclose(ours.transform(Q), ref.transform(Q) * signs, atol=1e-9)


def test_full_rank_round_trip_is_exact_and_fewer_components_lose_information():
    Q = _postures()
    assert SynergySpace(9).fit(Q).reconstruction_error_rad(Q) < 1e-12
    e2 = SynergySpace(2).fit(Q).reconstruction_error_rad(Q)
    e3 = SynergySpace(3).fit(Q).reconstruction_error_rad(Q)
    assert e3 < e2 and e2 > 1e-3


def test_box_mimics_and_jacobian():
    Q = _postures()
    space = SynergySpace(3).fit(Q)
    S = space.transform(Q)
    np.testing.assert_allclose(space.s_min_, S.min(axis=0))
    np.testing.assert_allclose(space.s_max_, S.max(axis=0))
    far = space.s_max_ * 10
    assert np.all(space.clip_to_box(far) <= space.s_max_ + 1e-15)
    J = space.joint_positions(S[:1])[0]
    j4 = svh.JOINT_NAMES.index("j4")
    q = space.inverse_transform(S[0])
    assert J[j4] == pytest.approx(1.44889 * q[0])
    # Jacobian against finite differences
    eps = 1e-6
    fd = np.stack([(space.inverse_transform(S[0] + eps * e) - space.inverse_transform(S[0] - eps * e)) / (2 * eps)
                   for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(space.jacobian(), fd, atol=1e-8)
    # limits: a synergy far outside the box violates a channel limit
    assert space.channel_limits_violation(far).max() > 0
    assert space.channel_limits_violation(S[0]).max() == 0


def test_save_load_round_trip(tmp_path):
    Q = _postures()
    space = SynergySpace(3).fit(Q)
    back = SynergySpace.load(space.save(tmp_path / "syn.npz"))
    np.testing.assert_array_equal(back.components_, space.components_)
    np.testing.assert_array_equal(back.transform(Q), space.transform(Q))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(LearningError, match="bad.npz"):
        SynergySpace.load(tmp_path / "bad.npz")


def test_bad_input():
    with pytest.raises(NotFittedError):
        SynergySpace().transform(np.zeros(9))
    with pytest.raises(LearningError, match=r"\(n, 9\)"):
        SynergySpace().fit(np.zeros((5, 8)))
    with pytest.raises(LearningError, match="NaN"):
        SynergySpace(2).fit(np.full((5, 9), np.nan))
    with pytest.raises(LearningError, match="n_components"):
        SynergySpace(5).fit(_postures(n=4))
    with pytest.raises(LearningError, match="do not vary"):
        SynergySpace(2).fit(np.ones((5, 9)))
