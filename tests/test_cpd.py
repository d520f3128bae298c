"""Coherent Point Drift: planted transforms recovered, normalisation, low rank, bad input."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from learning.cpd import NonRigidCPD, RigidCPD, e_step, e_step_truncated, gaussian_kernel, top_eigenpairs
from learning.cpd_kernel import block_cg, choose_kernel
from learning.errors import LearningError, PointCloudError


@pytest.fixture(autouse=True)
def one_blas_thread():
    """As register() does: multi-threaded OpenBLAS busy-waits and is many times slower on a loaded machine."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def anisotropic_blob(rng, n=250):
    return rng.standard_normal((n, 3)) * [3.0, 1.5, 0.7]


def smooth_field(p):
    return 0.12 * np.stack([np.sin(2 * p[:, 1]), np.cos(2 * p[:, 2]), np.sin(2 * p[:, 0])], axis=1)


def test_rigid_recovers_planted_similarity_on_permuted_points(rng):
    Y = anisotropic_blob(rng)
    R = Rotation.from_rotvec([0.3, -0.5, 0.4]).as_matrix()
    t, s = np.array([1.0, -2.0, 0.5]), 1.3
    perm = rng.permutation(len(Y))
    X = (s * Y @ R.T + t)[perm]
    TY, T = RigidCPD().register(X, Y)
    assert np.abs(T.R - R).max() < 1e-6
    assert np.abs(T.t - t).max() < 1e-6
    assert abs(T.s - s) < 1e-6
    assert np.abs(TY - X[np.argsort(perm)]).max() < 1e-6
    assert np.linalg.det(T.R) == pytest.approx(1.0)


def test_rigid_without_scale_keeps_unit_scale(rng):
    Y = anisotropic_blob(rng)
    R = Rotation.from_rotvec([0.0, 0.2, -0.6]).as_matrix()
    X = (Y @ R.T + [0.2, 0.1, -0.3])[rng.permutation(len(Y))]
    _, T = RigidCPD(scale=False).register(X, Y)
    assert T.s == 1.0
    assert np.abs(T.R - R).max() < 1e-6


def test_nonrigid_recovers_planted_smooth_deformation(rng):
    Y = rng.uniform(-1, 1, (300, 3))
    X_true = Y + smooth_field(Y)
    X = X_true[rng.permutation(len(Y))]
    TY, T = NonRigidCPD(beta=1.0, lam=1.0, tolerance=1e-7).register(X, Y)
    rms = np.sqrt(np.mean(np.sum((TY - X_true) ** 2, axis=1)))
    start = np.sqrt(np.mean(np.sum((Y - X_true) ** 2, axis=1)))
    assert rms < 0.02 * start  # 98 % of the planted displacement recovered
    np.testing.assert_allclose(TY, Y + T.G @ T.W, atol=1e-10)  # the contract T(Y) = Y + G W
    np.testing.assert_allclose(T.apply(Y), TY, atol=1e-9)  # the field evaluated anywhere agrees on Y


def test_nonrigid_is_equivariant_to_similarity_of_both_sets(rng):
    """Normalisation: registering (kX + c, kY + c) gives k T(Y) + c and W scaled by k."""
    Y = rng.uniform(-1, 1, (150, 3))
    X = Y + smooth_field(Y) + 0.01 * rng.standard_normal(Y.shape)
    k, c = 0.037, np.array([0.5, -1.0, 2.0])
    TY1, T1 = NonRigidCPD(max_iterations=60).register(X, Y)
    TY2, T2 = NonRigidCPD(max_iterations=60).register(k * X + c, k * Y + c)
    np.testing.assert_allclose(TY2, k * TY1 + c, atol=1e-9)
    np.testing.assert_allclose(T2.W, k * T1.W, atol=1e-9)
    np.testing.assert_allclose(T2.G, T1.G, atol=1e-12)
    # and "moving" normalisation equals no normalisation on sets pre-normalised by Y's statistics
    m = Y.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((Y - m) ** 2, axis=1)))
    TY3, _ = NonRigidCPD(max_iterations=60, normalize="none").register((X - m) / s, (Y - m) / s)
    np.testing.assert_allclose(TY3 * s + m, TY1, atol=1e-9)


def test_low_rank_kernel_matches_exact_when_rank_suffices(rng):
    Y = rng.uniform(-1, 1, (400, 3))
    X = Y + smooth_field(Y) + 0.005 * rng.standard_normal(Y.shape)
    TY, T = NonRigidCPD(max_iterations=40, kernel="exact").register(X, Y)
    TYk, Tk = NonRigidCPD(max_iterations=40, low_rank=120).register(X, Y)  # randomised eigenpairs
    assert np.abs(TYk - TY).max() < 1e-6
    np.testing.assert_allclose(TYk, Y + Tk.G @ Tk.W, atol=1e-10)
    assert Tk.kernel == "low_rank" and np.linalg.matrix_rank(Tk.W, tol=1e-12) <= 3
    TY30, _ = NonRigidCPD(max_iterations=40, low_rank=30).register(X, Y)  # too few: visibly different
    assert np.abs(TY30 - TY).max() > 10 * np.abs(TYk - TY).max()
    cpd = NonRigidCPD(max_iterations=40, kernel="low_rank")  # k from the spectrum
    TYa, Ta = cpd.register(X, Y)
    assert Ta.kernel == "low_rank" and cpd._K.rank < 400 // 4
    assert np.abs(TYa - TY).max() < 1e-5
    assert choose_kernel(Y, 2.0).mode == "exact"  # auto, below 1,000 points


@pytest.mark.parametrize("kwargs", [dict(beta=2.0, low_rank=30), dict(beta=0.5, low_rank=30), dict(beta=2.0),
                                    dict(beta=0.5, kernel="low_rank"), dict(beta=0.1, kernel="sparse"),
                                    dict(beta=0.1), dict(beta=0.5, kernel="exact")])
def test_apply_equals_the_fitted_points_in_every_kernel_form(rng, kwargs):
    """The field evaluated on Y is the fitted T(Y), whatever form of G the fit used (the old
    low-rank fit missed by 0.32 at beta = 2, k = 30 and by 107 at beta = 0.5)."""
    Y = rng.uniform(-1, 1, (500, 3)) * [0.05, 0.04, 0.06]  # metres, far from unit size
    X = Y + 0.4 * smooth_field(Y / 0.05) * 0.05 + 0.0005 * rng.standard_normal(Y.shape)
    TY, T = NonRigidCPD(max_iterations=30, **kwargs).register(X, Y)
    assert np.abs(T.apply(Y) - TY).max() <= 1e-9
    assert np.abs(Y + T.G @ T.W - TY).max() <= 1e-9
    Z = Y[:50] + 1e-3  # off the moving set: the same field as its kernel rows
    np.testing.assert_allclose(T.apply(Z), Z + T.field_kernel(Z) @ T.W, atol=1e-12)
    assert np.abs(TY - Y).max() > 1e-4  # it did move


@pytest.mark.parametrize("beta, k", [(0.5, 40), (2.0, 20), (0.2, 60)])
def test_low_rank_eigenpairs_match_dense_eigh(rng, beta, k):
    """Narrow kernels (slowly decaying spectrum) too: values and subspaces equal numpy's eigh."""
    Y = rng.uniform(-1, 1, (600, 3))
    G = gaussian_kernel(Y, Y, beta)
    lam, Q = top_eigenpairs(G, k)
    ref_vals, ref_vecs = np.linalg.eigh(G)
    ref_vals, ref_vecs = ref_vals[::-1][:k], ref_vecs[:, ::-1][:, :k]
    np.testing.assert_allclose(lam, ref_vals, rtol=1e-9, atol=1e-9 * ref_vals[0])
    np.testing.assert_allclose(Q.T @ Q, np.eye(k), atol=1e-9)
    assert np.abs(G @ Q - Q * lam).max() <= 1e-8 * lam[0]
    gap = np.abs(np.diff(ref_vals))
    distinct = np.r_[gap[0], np.minimum(gap[:-1], gap[1:])] > 1e-4 * ref_vals[0]  # eigenvalues apart from both sides
    overlap = np.abs(np.sum(Q[:, :-1] * ref_vecs[:, :-1], axis=0))[distinct]
    assert distinct.sum() >= k // 3
    np.testing.assert_allclose(overlap, 1.0, atol=1e-6)


def test_sparse_kernel_matches_exact_and_recovers_a_planted_narrow_deformation(rng):
    """A narrow kernel (beta = 0.08) on a sphere's surface: the truncated sparse fit equals the dense
    one and recovers a planted local bump."""
    u = rng.standard_normal((1000, 3))
    Y = u / np.linalg.norm(u, axis=1, keepdims=True)
    X_true = Y + 0.15 * np.exp(-np.sum((Y - [0.0, 0.0, 1.0]) ** 2, axis=1) / (2 * 0.4**2))[:, None] * Y
    X = X_true[rng.permutation(len(Y))]
    dense = NonRigidCPD(beta=0.08, lam=1.0, kernel="exact", max_iterations=60, normalize="none")
    sparse = NonRigidCPD(beta=0.08, lam=1.0, max_iterations=60, normalize="none", kernel="sparse")
    TYd, _ = dense.register(X, Y)
    TYs, Ts = sparse.register(X, Y)
    assert Ts.kernel == "sparse" and Ts.G.nnz < 0.15 * 1000**2
    assert choose_kernel(Y, 0.05).mode == "sparse" and choose_kernel(Y, 0.08).mode == "exact"  # auto: < 5 % kept
    assert np.abs(TYs - TYd).max() < 1e-6
    rms = np.sqrt(np.mean(np.sum((TYs - X_true) ** 2, axis=1)))
    assert rms < 0.7 * np.sqrt(np.mean(np.sum((Y - X_true) ** 2, axis=1)))


@pytest.mark.parametrize("sigma2, w", [(1e-3, 0.0), (2e-2, 0.2), (1e-6, 0.1)])
def test_truncated_e_step_equals_the_dense_one(rng, sigma2, w):
    X, Y = rng.uniform(-1, 1, (700, 3)), rng.uniform(-1, 1, (600, 3))
    X[:5] += 3.0  # far from every centroid: its nearest still carries it
    a, b = e_step(X, Y, sigma2, w), e_step_truncated(X, Y, sigma2, w)
    np.testing.assert_allclose(b.P1, a.P1, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(b.Pt1, a.Pt1, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(b.PX, a.PX, rtol=1e-7, atol=1e-9)
    assert b.log_sum == pytest.approx(a.log_sum, rel=1e-9)


def test_block_cg_solves_spd_systems(rng):
    import scipy.sparse

    A = scipy.sparse.random(300, 300, density=0.02, random_state=1)
    S = (A @ A.T + 0.1 * scipy.sparse.identity(300)).tocsr()
    B = rng.standard_normal((300, 3))
    X = block_cg(S, B, 1.0 / S.diagonal(), rtol=1e-12, max_iterations=2000)
    np.testing.assert_allclose(S @ X, B, atol=1e-9)
    assert block_cg(S, B, 1.0 / S.diagonal(), rtol=1e-12, max_iterations=2) is None  # not in 2 steps: say so


def test_e_step_matches_dense_formula_with_outliers(rng):
    X, Y = rng.standard_normal((40, 3)), rng.standard_normal((30, 3))
    sigma2, w = 0.3, 0.2
    d2 = np.sum((X[None, :, :] - Y[:, None, :]) ** 2, axis=2)  # (M, N), reference formula
    c = (2 * np.pi * sigma2) ** 1.5 * w / (1 - w) * 30 / 40
    num = np.exp(-d2 / (2 * sigma2))
    P = num / (num.sum(axis=0) + c)
    post = e_step(X, Y, sigma2, w, chunk_elements=64)  # several chunks
    np.testing.assert_allclose(post.P1, P.sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(post.Pt1, P.sum(axis=0), rtol=1e-12)
    np.testing.assert_allclose(post.PX, P @ X, rtol=1e-12, atol=1e-15)
    assert post.log_sum == pytest.approx(np.sum(np.log(num.sum(axis=0) + c)), rel=1e-12)


def test_e_step_survives_tiny_sigma2(rng):
    X = rng.standard_normal((20, 3))
    post = e_step(X, X + 1e-3, 1e-12)  # exp(-d²/2σ²) underflows without the per-column shift
    np.testing.assert_allclose(post.Pt1, 1.0)
    np.testing.assert_allclose(post.PX, X)


def test_outliers_are_down_weighted(rng):
    Y = anisotropic_blob(rng, 200)
    R = Rotation.from_rotvec([0.0, 0.0, 0.4]).as_matrix()
    X = np.vstack([Y @ R.T, rng.uniform(-15, 15, (60, 3))])  # 23 % uniform clutter
    _, T = RigidCPD(scale=False, w=0.3).register(X, Y)
    assert np.abs(T.R - R).max() < 1e-3


def test_gaussian_kernel_values():
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(gaussian_kernel(A, A, 2.0), [[1, np.exp(-1 / 8)], [np.exp(-1 / 8), 1]])


@pytest.mark.parametrize("X, Y, message", [
    (np.zeros((0, 3)), np.ones((5, 3)), "empty"),
    (np.ones((5, 3)), np.array([[0.0, np.nan, 1.0]] * 5), "NaN"),
    (np.ones((5, 3)), np.ones((5, 2)), "3 coordinates"),
    (np.ones(6), np.ones((5, 3)), "shape"),
    (np.random.default_rng(0).random((5, 3)), np.ones((5, 3)), "degenerate"),
    ("points", np.ones((5, 3)), "array"),
])
def test_bad_inputs_raise_clear_errors(X, Y, message):
    for cpd in (RigidCPD(), NonRigidCPD()):
        with pytest.raises(PointCloudError, match=message):
            cpd.register(X, Y)


def test_bad_parameters_raise():
    with pytest.raises(LearningError, match="w must be"):
        NonRigidCPD(w=1.0)
    with pytest.raises(LearningError, match="normalize"):
        RigidCPD(normalize="unit")
    with pytest.raises(LearningError, match="beta"):
        NonRigidCPD(beta=0.0)
    assert issubclass(PointCloudError, LearningError)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.floats(1e-6, 10.0), st.floats(0.0, 0.9), st.integers(0, 2**31 - 1))
def test_e_step_posteriors_are_probabilities(M, N, sigma2, w, seed):
    rng = np.random.default_rng(seed)
    X, Y = rng.standard_normal((N, 3)), rng.standard_normal((M, 3))
    post = e_step(X, Y, sigma2, w, chunk_elements=50)
    assert np.all(post.Pt1 >= 0) and np.all(post.Pt1 <= 1 + 1e-12)  # each point's share of the mixture
    if w == 0:
        np.testing.assert_allclose(post.Pt1, 1.0, rtol=1e-12)
    assert post.Np == pytest.approx(post.Pt1.sum(), rel=1e-9, abs=1e-300)
    assert np.all(np.isfinite(post.PX)) and np.isfinite(post.log_sum)
