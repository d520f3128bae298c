"""Shape inference from one partial view (paper Sec. V, Eq. 3-4): latent shape x and pose θ.

The model points of latent ``x`` are ``z_m(x) = Z0_m + Σ_k x_k B_km`` (the shape space's affine
map ``T(C, W(x))``), placed by the rigid transform ``Θ(z, θ) = R(θ) z + t``. As in CPD, the model
points are the centroids of a Gaussian mixture (variance σ², uniform outliers of weight ``w``)
and the observed points ``O`` (N, 3) its data. EM alternates

* E-step: the soft weights ``P[m, n]`` of Eq. 4 (:func:`learning.cpd.e_step`), summarised by
  ``P1`` (M,), ``PO = P O`` (M, 3) and ``Σ_n Pt1_n |O_n|²``;
* M-step: a few L-BFGS-B steps on Eq. 3 plus a Gaussian prior on the latent,

      E(x, θ) = Σ_mn P_mn |O_n - R z_m(x) - t|² + σ² ρ Σ_k x_k² / λ_k
              = Σ_n Pt1_n |O_n|² - 2 Σ_m PO_m · y_m + Σ_m P1_m |y_m|² + σ² ρ Σ_k x_k² / λ_k,

  ``y_m = R z_m + t``, ``λ_k`` the latent variances, with the analytic gradient
  ``∂E/∂y_m = 2 (P1_m y_m - PO_m)``, ``∂E/∂t = Σ_m ∂E/∂y_m``, ``∂E/∂x_k = Σ_m (Rᵀ ∂E/∂y_m) · B_km
  + 2 σ² ρ x_k / λ_k``, ``∂E/∂r_i = <∂R/∂r_i, Σ_m ∂E/∂y_m z_mᵀ>``;
* σ² ← max(data term / (3 Σ P), σ²_min): the variance anneals as the fit tightens.

Rotation: ``"yaw"`` (about the up axis z: an upright object on a table), ``"full"`` (axis-angle
r, derivative of Gallego & Yezzi 2015) or ``"none"``. The coarse start: latent 0 (mean shape),
identity rotation (upright prior), the model's xy centroid on the view's and its bottom on
the table (``table_z_m``; then t_z stays there: the object stands on the table, whose plane
the segmentation found) or on the lowest observed point (then t_z is optimised too).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import scipy.optimize
from threadpoolctl import threadpool_limits

from learning.cpd import RigidCPD, as_points, e_step, initial_sigma2
from learning.errors import LearningError
from learning.point_clouds import config_from_toml
from learning.shape_space import ShapeSpace, farthest_point_subsample
from learning.visibility import FreeSpace, FreeSpaceConfig, best_yaw
from scipy.spatial import cKDTree

ROTATIONS = ("yaw", "full", "none")


@dataclass(frozen=True)
class InferenceConfig:
    """rotation: "yaw" | "full" | "none" ("yaw"). w: outlier weight of the mixture (0.1).
    max_iterations: EM iterations (60). tolerance: stop when σ² changes by less than this
    fraction (1e-3). inner_iterations: L-BFGS-B iterations per M-step (5). latent_prior: ρ,
    weight of the Gaussian latent prior (1.0; 0 = none). latent_bound_std: |x_k| ≤ this many
    standard deviations (3.0). sigma2_min_m2: floor of σ² [m²] ((1.5 mm)²; about the sensor
    noise). model_points / observed_points: farthest-point thinning of the dense model (the
    deformation field applied to the full canonical cloud) and of the view for the fit (400 / 300;
    700 model points cost 1.7x the time for 0.04 mm less Chamfer on the generated glasses).
    start: the coarse xy placement, "centroid" (the view's) or "arc" (the centre of the circle through
    the view's xy points: a half view of a round object; :func:`initial_translation`) or "multi"
    (the centroid and four shifts by half the model's xy radius, each fitted; the one whose model
    lies closest to the view is kept).
    sigma2_start: the first σ², "all_pairs" (CPD's mean squared distance over all pairs) or "nearest"
    (default; 4 × the mean squared distance from each observed point to its nearest model point, at most the
    former): from a wide start the EM first matches the centroids, which pulls a full model into a
    half view; a start that is already close needs only a local σ.
    outlier_volume: the uniform outlier density, "cpd" (1/N, CPD's choice for unit-size sets: in
    metres it makes the outlier term about 1e5 times too small, so ``w`` does nothing) or "model"
    (1 / the bounding-box volume of the model).
    yaw_search: after the fit, sweep the yaw about the object's axis and refit from the best
    hypothesis (``learning.visibility.best_yaw``: the view's data term, plus its free space when
    ``camera_eye_m``, the camera's position in the view's frame [m], is given): objects with parts
    (a mug's handle) whose yaw a local fit from the upright start cannot find, or that a hidden
    part leaves free.
    """

    rotation: str = "yaw"
    w: float = 0.1
    max_iterations: int = 60
    tolerance: float = 1e-3
    inner_iterations: int = 5
    latent_prior: float = 1.0
    latent_bound_std: float = 3.0
    sigma2_min_m2: float = 1.5e-3**2
    model_points: int = 400
    observed_points: int = 300
    start: str = "centroid"
    sigma2_start: str = "nearest"
    outlier_volume: str = "cpd"
    yaw_search: bool = False
    camera_eye_m: tuple[float, float, float] | None = None

    @classmethod
    def from_toml(cls, path) -> "InferenceConfig":
        """The config from a TOML file of its fields (unknown keys are an error)."""
        return config_from_toml(cls, path, LearningError)

    def __post_init__(self):
        if self.rotation not in ROTATIONS:
            raise LearningError(f"rotation must be one of {ROTATIONS}, got {self.rotation!r}")
        if self.start not in ("centroid", "arc", "multi"):
            raise LearningError(f"start must be 'centroid', 'arc' or 'multi', got {self.start!r}")


@dataclass(frozen=True)
class InferenceResult:
    """x (K,) latent shape; R (3, 3), t (3,) model-to-view pose; rotation_params (0, 1 or 3,);
    model_m (M0, 3) the reconstructed full model (the deformed dense canonical cloud,
    :meth:`ShapeSpace.dense_shape`) in the view's frame; model_local_m (M0, 3) in the object frame; iterations, sigma2_m2 (final σ²), energy (final E), time_s, converged."""

    x: np.ndarray
    R: np.ndarray
    t: np.ndarray
    rotation_params: np.ndarray
    model_m: np.ndarray
    model_local_m: np.ndarray
    iterations: int
    sigma2_m2: float
    energy: float
    time_s: float
    converged: bool


def rotation_and_derivatives(rotation: str, r: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """R (3, 3) and [∂R/∂r_i] for the rotation parameters r (0, 1 or 3 values)."""
    if rotation == "none":
        return np.eye(3), []
    if rotation == "yaw":
        c, s = np.cos(r[0]), np.sin(r[0])
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), [np.array([[-s, -c, 0.0], [c, -s, 0.0],
                                                                                   [0.0, 0.0, 0.0]])]
    theta = float(np.linalg.norm(r))
    K = _hat(r)
    if theta < 1e-9:
        return np.eye(3) + K, [_hat(e) for e in np.eye(3)]
    R = np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K
    I_R = np.eye(3) - R
    return R, [(r[i] * K + _hat(np.cross(r, I_R[:, i]))) / theta**2 @ R for i in range(3)]


def _hat(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class _Energy:
    """Eq. 3 + latent prior for fixed E-step weights; ``__call__(p) -> (E, ∂E/∂p)``, p = [x, r, t]."""

    def __init__(self, Z0, B, rotation, prior_inv_var):
        self.Z0, self.B, self.rotation, self.prior_inv_var = Z0, B, rotation, prior_inv_var
        self.K, self.nr = B.shape[0], {"none": 0, "yaw": 1, "full": 3}[rotation]

    def set_weights(self, P1, PO, sum_PtO2, sigma2) -> None:
        self.P1, self.PO, self.sum_PtO2, self.sigma2 = P1, PO, sum_PtO2, sigma2

    def split(self, p):
        return p[: self.K], p[self.K:self.K + self.nr], p[self.K + self.nr:]

    def points(self, p) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
        x, r, t = self.split(p)
        z = self.Z0 + np.tensordot(x, self.B, axes=1)
        R, dR = rotation_and_derivatives(self.rotation, r)
        return z, z @ R.T + t, R, dR

    def data_term(self, y) -> float:
        return float(self.sum_PtO2 - 2 * np.sum(self.PO * y) + self.P1 @ np.sum(y * y, axis=1))

    def __call__(self, p) -> tuple[float, np.ndarray]:
        x = p[: self.K]
        z, y, R, dR = self.points(p)
        prior = self.sigma2 * self.prior_inv_var
        E = self.data_term(y) + float(np.sum(prior * x * x))
        g_y = 2.0 * (self.P1[:, None] * y - self.PO)  # (M, 3)
        g_z = g_y @ R
        g_x = np.einsum("md,kmd->k", g_z, self.B) + 2.0 * prior * x
        Gz = g_y.T @ z
        g_r = np.array([np.sum(d * Gz) for d in dR])
        return E, np.concatenate([g_x, g_r, g_y.sum(axis=0)])


def initial_translation(model_m: np.ndarray, observed_m: np.ndarray, table_z_m: float | None = None,
                        start: str = "centroid") -> np.ndarray:
    """Coarse t (3,): model bottom onto the table (or the lowest point); the model's xy centroid onto
    the view's (``start="centroid"``) or onto the centre of the circle fitted to the xy points of the
    view's sides (``"arc"``: a view sees the near side of the object, whose centre lies behind the
    points; the centroid is kept when the circle is more than twice the model's xy radius away)."""
    t = np.empty(3)
    centre = observed_m[:, :2].mean(axis=0)
    if start == "arc":  # the circle through the side points (the lowest 15 % of the height, a base, left out)
        z = observed_m[:, 2]
        side = observed_m[z > z.min() + 0.15 * (z.max() - z.min())]
        arc = circle_centre_xy(side[:, :2]) if len(side) >= 3 else None
        r_model = float(np.sqrt(np.mean(np.sum((model_m[:, :2] - model_m[:, :2].mean(axis=0)) ** 2, axis=1))))
        if arc is not None and np.linalg.norm(arc - centre) < 2.0 * r_model:
            centre = arc
    t[:2] = centre - model_m[:, :2].mean(axis=0)
    bottom = observed_m[:, 2].min() if table_z_m is None else table_z_m
    t[2] = bottom - model_m[:, 2].min()
    return t


def circle_centre_xy(xy: np.ndarray) -> np.ndarray | None:
    """Centre (2,) of the least-squares circle through points (n, 2) (Kåsa's algebraic fit), or None."""
    A = np.c_[2.0 * xy, np.ones(len(xy))]
    sol, *_ = np.linalg.lstsq(A, np.sum(xy * xy, axis=1), rcond=None)
    return sol[:2] if np.all(np.isfinite(sol)) else None


def infer_shape(space: ShapeSpace, observed_m, config: InferenceConfig | None = None,
                table_z_m: float | None = None) -> InferenceResult:
    """Latent shape and pose of the category instance seen in ``observed_m`` (N, 3) [m, z up].

    BLAS runs single-threaded meanwhile (its threads only add overhead on these small products).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _infer(space, observed_m, config or InferenceConfig(), table_z_m)


def _infer(space: ShapeSpace, observed_m, cfg: InferenceConfig, table_z_m: float | None) -> InferenceResult:
    t_start = time.perf_counter()
    O_full = as_points(observed_m, "observed cloud", dims=3, min_points=10)
    O = O_full[farthest_point_subsample(O_full, cfg.observed_points, 0)]
    Z0_all, B_all = space.dense_linear_basis()
    sub = (space.dense_subsample(cfg.model_points) if hasattr(space, "dense_subsample")
           else farthest_point_subsample(Z0_all, cfg.model_points, 0))
    ev = np.maximum(space.explained_variance_, 1e-300)
    energy = _Energy(Z0_all[sub], B_all[:, sub], cfg.rotation, cfg.latent_prior / ev)
    K, nr = energy.K, energy.nr
    bound = cfg.latent_bound_std * np.sqrt(ev)
    starts = [initial_translation(Z0_all, O_full, table_z_m, "arc" if cfg.start == "arc" else "centroid")]
    if cfg.start == "multi":  # the centroid and four shifts by half the model's xy radius
        r_xy = float(np.sqrt(np.mean(np.sum((Z0_all[:, :2] - Z0_all[:, :2].mean(axis=0)) ** 2, axis=1))))
        starts += [starts[0] + 0.5 * r_xy * np.array([c, s, 0.0]) for c, s in ((1, 0), (-1, 0), (0, 1), (0, -1))]
    best = None
    for t0 in starts:
        p = np.concatenate([np.zeros(K + nr), t0])
        bounds = [(-b, b) for b in bound] + [(None, None)] * (nr + 2)
        bounds.append((None, None) if table_z_m is None else (p[-1], p[-1]))  # standing on the table: t_z fixed
        run = _em(energy, O, p, bounds, cfg)
        if best is None or run[-1] < best[-1]:
            best = run
    if cfg.yaw_search and cfg.rotation == "yaw":
        best = _yaw_search(energy, O, O_full, best, bounds, cfg, table_z_m)
    p, it, sigma2, E, converged, _ = best
    x, r, t = energy.split(p)
    R, _ = rotation_and_derivatives(cfg.rotation, r)
    local = Z0_all + np.tensordot(x, B_all, axes=1)  # = space.dense_shape(x), from the basis already built
    return InferenceResult(x.copy(), R, t.copy(), r.copy(), local @ R.T + t, local, it, sigma2, E,
                           time.perf_counter() - t_start, converged)


def _yaw_search(energy: _Energy, O, O_full, best, bounds, cfg: InferenceConfig, table_z_m):
    """The fit refitted from the best yaw hypothesis of :func:`learning.visibility.best_yaw`."""
    eye = cfg.camera_eye_m
    free = FreeSpace(O_full, eye if eye is not None else np.zeros(3), table_z_m,
                     FreeSpaceConfig() if eye is not None else FreeSpaceConfig(weight=0.0))
    z, _, R, _ = energy.points(best[0])
    phi, _ = best_yaw(free, z, R, energy.split(best[0])[2])
    if phi == 0.0:
        return best
    p = best[0].copy()
    p[energy.K] += phi
    return _em(energy, O, p, bounds, cfg)


def _em(energy: _Energy, O: np.ndarray, p: np.ndarray, bounds: list, cfg: InferenceConfig):
    """EM from parameters p: (p, iterations, σ², E, converged, mean distance view -> model)."""
    sum_O2 = np.sum(O * O, axis=1)
    _, y, _, _ = energy.points(p)
    volume = float(np.prod(np.ptp(y, axis=0) + 1e-3)) if cfg.outlier_volume == "model" else None
    sigma2 = initial_sigma2(O, y)
    if cfg.sigma2_start == "nearest":  # a partial view: a wide start drags the model's centroid onto the view's
        sigma2 = min(sigma2, 4.0 * float(np.mean(cKDTree(y).query(O)[0] ** 2)) + cfg.sigma2_min_m2)
    E, converged, it = np.nan, False, 0
    for it in range(1, cfg.max_iterations + 1):
        post = e_step(O, y, sigma2, cfg.w, volume=volume)
        if post.Np <= 1e-12:
            raise LearningError("shape inference: every observed point is an outlier; is the view of this category "
                                "and in metres?")
        energy.set_weights(post.P1, post.PX, float(post.Pt1 @ sum_O2), sigma2)
        res = scipy.optimize.minimize(energy, p, jac=True, method="L-BFGS-B", bounds=bounds,
                                      options={"maxiter": cfg.inner_iterations})
        p, E = res.x, float(res.fun)
        _, y, _, _ = energy.points(p)
        new_sigma2 = max(energy.data_term(y) / (3.0 * post.Np), cfg.sigma2_min_m2)
        change = abs(new_sigma2 - sigma2) / sigma2
        sigma2 = new_sigma2
        if change < cfg.tolerance:
            converged = True
            break
    return p, it, sigma2, E, converged, float(cKDTree(y).query(O)[0].mean())


def rigid_baseline(space: ShapeSpace, observed_m, w: float = 0.1, table_z_m: float | None = None,
                   latent=None) -> np.ndarray:
    """The dense canonical model (or ``space.dense_shape(latent)``) placed on the view by rigid CPD
    (no scale) of its thinned points, from the same coarse start as :func:`infer_shape`: (M0, 3)."""
    model = space.canonical_ if latent is None else space.shape(latent)
    dense = space.canonical_dense_ if latent is None else space.dense_shape(latent)
    O = as_points(observed_m, "observed cloud", dims=3, min_points=10)
    t0 = initial_translation(model, O, table_z_m)
    _, T = RigidCPD(scale=False, w=w, tolerance=1e-6).register(O, model + t0)
    return T.apply(dense + t0)


def rigid_scale_baseline(space: ShapeSpace, observed_m, config: InferenceConfig | None = None,
                         table_z_m: float | None = None) -> np.ndarray:
    """The dense canonical model fitted to the view by a similarity under the same constraints and EM
    as :func:`infer_shape` (same rotation model, start, table height, outliers, σ² schedule): the
    one "latent" is a scale about the model's bottom centre, ``z(s) = Z0 + s (Z0 - c)`` (size ×(1 + s),
    |s| ≤ 0.5, no prior). Returns the placed model (M0, 3)."""
    cfg = config or InferenceConfig()
    Z0 = space.canonical_dense_
    c = np.array([*Z0[:, :2].mean(axis=0), Z0[:, 2].min()])
    basis = _FixedBasis(Z0, (Z0 - c)[None])
    with threadpool_limits(limits=1, user_api="blas"):
        res = _infer(basis, observed_m, replace(cfg, latent_prior=0.0, latent_bound_std=1.0), table_z_m)
    return res.model_m


class _FixedBasis:
    """The two things :func:`_infer` asks of a shape space, for a given affine basis (Z0, B)."""

    def __init__(self, Z0: np.ndarray, B: np.ndarray):
        self._Z0, self._B = Z0, B
        self.explained_variance_ = np.full(B.shape[0], 0.25)  # with latent_bound_std 1: |s| <= 0.5

    def dense_linear_basis(self):
        return self._Z0, self._B


def chamfer_distance(A, B) -> float:
    """Symmetric Chamfer distance [m]: ½ (mean_a min_b |a - b| + mean_b min_a |a - b|)."""
    A, B = as_points(A, "A", dims=3), as_points(B, "B", dims=3)
    return 0.5 * float(cKDTree(B).query(A)[0].mean() + cKDTree(A).query(B)[0].mean())
