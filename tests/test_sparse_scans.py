"""Sparse-scan category, canonical choice (medoid, mean shape), fit-quality warning, fair baseline."""

import importlib.util
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from learning.canonical import mean_shape, medoid_index
from learning.cpd import e_step
from learning.shape_inference import InferenceConfig, chamfer_distance, infer_shape, rigid_scale_baseline
from learning.errors import ShapeSpaceError
from learning.shape_cv import cross_validate, folds
from learning.shape_space import ShapeSpace, ShapeSpaceConfig, ShapeSpaceWarning
from learning.sparse_scans import ScanConfig, half_views, sparse_scan


def cylinder(radius, height, n=1500, seed=0):
    rng = np.random.default_rng(seed)
    a, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, height, n)
    return np.c_[radius * np.cos(a), radius * np.sin(a), z]


def test_sparse_scan_is_sparse_one_sided_noisy_and_holed(rng):
    clean = cylinder(0.035, 0.12, 3000)
    cfg = ScanConfig(n_points=(300, 300), noise_m=0.0015, density_contrast=2.0)
    scan = sparse_scan(clean, rng, cfg)
    assert len(scan) == 300
    d = cKDTree(clean).query(scan)[0]
    assert 0.0008 < d.mean() < 0.003  # about the noise (the nearest clean point is a bit closer than the true one)
    halves = half_views(scan)
    assert [n for n, _ in halves] == ["-x", "+x", "-y", "+y"]
    assert len(halves[0][1]) + len(halves[1][1]) == len(scan) == len(halves[2][1]) + len(halves[3][1])
    counts = [len(v) for _, v in halves]
    assert max(counts) > 1.3 * min(counts)  # the density is one-sided


def test_medoid_is_the_middle_instance():
    clouds = [cylinder(r, 0.1, 400, seed=i) for i, r in enumerate([0.02, 0.03, 0.035, 0.04, 0.06])]
    assert medoid_index(clouds) in (2, 3) and medoid_index(clouds[::-1]) in (1, 2)


def test_mean_shape_takes_training_points_back_to_the_canonical_frame(rng):
    C = cylinder(0.03, 0.1, 300, seed=1)
    shift = np.array([0.004, 0.0, 0.002])  # planted fields: pure translations
    clouds = [cylinder(0.03, 0.1, 300, seed=s) + k * shift for s, k in ((2, 1), (3, -1), (4, 2))]
    deformed = [C + k * shift for k in (1, -1, 2)]
    M = mean_shape(C, deformed, clouds, k_smooth=1)
    assert len(M) == 900
    np.testing.assert_allclose(np.hypot(M[:, 0], M[:, 1]), 0.03, atol=1e-12)  # back on the canonical surface
    assert M[:, 2].min() >= 0.0 and M[:, 2].max() <= 0.1


def test_fit_quality_warning(rng):
    clouds = [cylinder(r, h, 250, seed=i) for i, (r, h) in enumerate([(0.03, 0.1), (0.035, 0.09), (0.028, 0.12),
                                                                        (0.04, 0.1)])]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        space = ShapeSpace(ShapeSpaceConfig(canonical_points=150, training_points=250)).fit(clouds[0], clouds)
    assert np.all(space.fit_rms_m_ <= 2.0 * space.fit_spacing_m_)
    stiff = ShapeSpaceConfig(canonical_points=150, training_points=250, lam=1e6, max_iterations=20)
    with pytest.warns(ShapeSpaceWarning, match="fits .* poorly"):
        ShapeSpace(stiff).fit(cylinder(0.01, 0.03, 250), clouds)  # a tiny, stiff canonical cannot reach them


def test_mean_canonical_is_dense_and_fits_at_least_as_well():
    clouds = [cylinder(r, h, 250, seed=i) for i, (r, h) in enumerate([(0.03, 0.1), (0.035, 0.09), (0.028, 0.12),
                                                                        (0.04, 0.1), (0.033, 0.11)])]
    cfg = dict(canonical_points=150, training_points=250)
    given = ShapeSpace(ShapeSpaceConfig(**cfg)).fit(clouds[0], clouds)
    mean = ShapeSpace(ShapeSpaceConfig(canonical="mean", **cfg)).fit(clouds[0], clouds)
    assert len(mean.canonical_dense_) == sum(map(len, clouds)) > len(given.canonical_dense_)
    assert np.all(mean.fit_rms_m_ <= 2.0 * mean.fit_spacing_m_)  # it still represents every instance
    assert mean.fit_rms_m_.mean() <= 1.25 * given.fit_rms_m_.mean()


def test_rigid_scale_baseline_recovers_a_planted_scale_on_the_table():
    clouds = [cylinder(r, h, 300, seed=i) for i, (r, h) in enumerate([(0.03, 0.1), (0.035, 0.09), (0.028, 0.12),
                                                                        (0.04, 0.1)])]
    space = ShapeSpace(ShapeSpaceConfig(canonical_points=150, training_points=300)).fit(clouds[0], clouds)
    truth = 1.2 * space.canonical_dense_ + [0.05, -0.02, 0.0]  # 20 % larger, standing on z = 0
    view = truth[truth[:, 1] < -0.02]
    placed = rigid_scale_baseline(space, view, InferenceConfig(), table_z_m=0.0)
    assert chamfer_distance(placed, truth) < 0.25 * chamfer_distance(space.canonical_dense_ + [0.05, -0.02, 0.0], truth)
    assert abs(np.ptp(placed[:, 2]) - np.ptp(truth[:, 2])) < 0.004


def test_outlier_volume_in_the_e_step_matches_the_formula(rng):
    X, Y = rng.normal(0, 0.03, (40, 3)), rng.normal(0, 0.03, (30, 3))
    sigma2, w, V = 1e-4, 0.2, 2e-4
    d2 = np.sum((X[None] - Y[:, None]) ** 2, axis=2)
    num = np.exp(-d2 / (2 * sigma2))
    c = (2 * np.pi * sigma2) ** 1.5 * w / (1 - w) * 30 / V
    post = e_step(X, Y, sigma2, w, volume=V)
    np.testing.assert_allclose(post.P1, (num / (num.sum(axis=0) + c)).sum(axis=1), rtol=1e-10)
    assert post.Pt1.mean() < e_step(X, Y, sigma2, w).Pt1.mean()  # in metres CPD's 1/N outliers hardly count


def _small_space(latent_dim=3, beta=1.0):
    clouds = [cylinder(r, h, 200, seed=i) for i, (r, h) in enumerate([(0.03, 0.1), (0.035, 0.09), (0.028, 0.12),
                                                                        (0.04, 0.1), (0.033, 0.08)])]
    cfg = ShapeSpaceConfig(canonical_points=120, training_points=200, latent_dim=latent_dim, beta=beta)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShapeSpaceWarning)
        return clouds, ShapeSpace(cfg).fit(clouds[0], clouds)


def test_with_latent_dim_is_the_space_a_smaller_fit_gives(tmp_path):
    _, big = _small_space(3)
    _, small = _small_space(2)
    cut = big.with_latent_dim(2)
    assert cut.latent_dim == 2 and cut.config.latent_dim == 2 and big.latent_dim == 3  # the original is untouched
    scale = np.abs(small.latents_).max()
    np.testing.assert_allclose(cut.latents_, small.latents_, atol=1e-5 * scale)  # same axes, same signs
    np.testing.assert_allclose(cut.explained_variance_, small.explained_variance_, rtol=1e-6)
    x = np.array([0.8, -0.5]) * np.sqrt(small.explained_variance_)
    np.testing.assert_allclose(cut.dense_shape(x), small.dense_shape(x), atol=1e-7)
    assert np.abs(cut.dense_shape(x) - big.dense_shape(np.r_[0.0, 0.0, 0.0])).max() > 1e-3  # x moves it
    assert cut.dense_linear_basis()[1].shape[0] == 2 and big.dense_linear_basis()[1].shape[0] == 3
    loaded = ShapeSpace.load(cut.save(tmp_path / "cut.npz"))
    assert loaded.latent_dim == 2
    np.testing.assert_allclose(loaded.dense_shape(x), cut.dense_shape(x), atol=1e-12)
    with pytest.raises(ShapeSpaceError):
        big.with_latent_dim(4)


def test_folds_cover_the_clouds_once():
    parts = folds(10, 3, random_state=1)
    assert len(parts) == 3 and sorted(np.concatenate(parts).tolist()) == list(range(10))
    assert min(map(len, parts)) >= 3
    with pytest.raises(ShapeSpaceError):
        folds(3, 4)


def test_cross_validation_scores_are_held_out_half_view_reconstructions():
    clouds = [cylinder(r, h, 300, seed=i) for i, (r, h) in enumerate([(0.03, 0.1), (0.045, 0.08), (0.022, 0.12),
                                                                        (0.04, 0.1), (0.026, 0.07), (0.034, 0.09)])]
    base = ShapeSpaceConfig(canonical="mean", canonical_points=100, training_points=300)
    inference = InferenceConfig(model_points=120, max_iterations=15)
    res = cross_validate(clouds, betas=(1.0,), lams=(2.0, 1e4), latent_dims=(1, 2), n_folds=2, base=base,
                         inference=inference, random_state=3)
    assert set(res.scores) == {(1.0, lam, k) for lam in (2.0, 1e4) for k in (1, 2)}
    assert all(0 < v < 0.03 for v in res.scores.values())  # Chamfer of a reconstruction, in metres
    assert len(set(res.scores.values())) == 4  # each candidate is its own space
    assert res.best == min(res.scores, key=res.scores.get)
    assert res.config().lam == res.best[1] and res.config().latent_dim == res.best[2]
    # the score of (β = 1, λ = 2, K = 1), computed by hand: fit on one fold (latent_dim = 1 directly), infer
    # every half view of the other, Chamfer against the whole held-out cloud; the mean over both folds
    errors = []
    for held in folds(len(clouds), 2, random_state=3):
        train = [clouds[i] for i in range(len(clouds)) if i not in held]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ShapeSpaceWarning)
            space = ShapeSpace(replace(base, latent_dim=1)).fit(train[medoid_index(train)], train)
        for i in held:
            for _, view in half_views(clouds[i]):
                errors.append(chamfer_distance(infer_shape(space, view, inference, table_z_m=0.0).model_m, clouds[i]))
    assert res.scores[(1.0, 2.0, 1)] == pytest.approx(np.mean(errors), rel=1e-3)


def _benchmark():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "sparse_scans.py"
    spec = importlib.util.spec_from_file_location("benchmarks.sparse_scans", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_sparse_scan_reconstruction_beats_the_hindsight_best_training_scan():
    """Issue 15's acceptance on the benchmark's category (seed 0: 10 training scans, 3 test scans, 12 half
    views), with the benchmark's fixed settings: the mean reconstruction error is at most the hindsight-best
    training scan's. About 40 s of CPU (minutes of wall time on a loaded machine)."""
    r = _benchmark().evaluate(10, 3, 0, echo=lambda *a, **k: None)
    assert len(r["ours"]) == 12
    assert r["ours"].mean() <= r["hindsight"].mean(), (r["ours"].mean(), r["hindsight"].mean())
    assert np.all(r["ours"] < 0.02)  # no view is lost
