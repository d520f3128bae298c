"""Category shape space (paper Sec. V): CPD deformations of a canonical model, reduced by PCA-EM.

The canonical model ``C`` (M, 3) is the moving set of a non-rigid CPD onto each training cloud
``T_i`` (the fixed set), ``T_i ≈ C + G W_i`` (Eq. 2). ``C`` and ``G`` are shared by all
instances (CPD normalises both sets by the mean and RMS radius of ``C``, so ``G`` and ``β`` are
relative to the canonical model's size and the ``W_i`` are comparable). Each instance gives 3M
features, standardised (zero mean, unit variance per feature; a feature with no variance keeps
scale 1) and reduced by PCA-EM to ``latent_dim`` coordinates ``x``. The features are

* ``features="coefficients"``: the flattened ``W_i``, as the paper writes it. ``G`` is badly
  conditioned, so ``W_i`` carries large components along ``G``'s near-null eigenvectors that
  hardly move a point; PCA then finds those instead of the shape (measured on the generated
  spheres: the first component explains 18 % and correlates with the radius at |r| = 0.72);
* ``features="displacement"`` (default): the flattened displacement field ``G W_i`` (m), the
  same deformation seen through ``G`` (first sphere component: 68 %, |r| = 0.998).

Every PCA component is a combination ``Σ_i a_ki z_i`` of the centred training features, so the
same combination of the ``W_i`` gives the deformation in the paper's form, for either choice:

    W(x) = W̄ + Σ_k x_k A_k,  A_k = Σ_i a_ki (W_i - W̄)        T(C, W(x)) = C + G W(x)

affine in ``x``: ``T(C, W(x)) = Z0 + Σ_k x_k B_k`` with ``Z0 = C + G W̄``, ``B_k = G A_k``
(:meth:`ShapeSpace.linear_basis`).
Moving ``x`` through the latent space (e.g. ``x ~ N(0, diag(explained_variance_))``) gives new
instances. A fitted space saves to and loads from one ``.npz`` file with JSON metadata.
"""

from __future__ import annotations

import json
import warnings
import zipfile
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from learning.canonical import mean_shape
from learning.cpd import NonRigidCPD, as_points, gaussian_kernel, truncated_kernel
from learning.errors import NotFittedError, ShapeSpaceError
from learning.pca_em import PCAEM
from learning.point_clouds import config_from_toml
from scipy.spatial import cKDTree
from tqdm import tqdm

FORMAT = "exograsp.shape_space/1"


@dataclass(frozen=True)
class ShapeSpaceConfig:
    """Building a shape space.

    latent_dim: latent coordinates kept (2). features: "displacement" (G W_i, default) or
    "coefficients" (W_i, the paper's literal choice; see the module docstring). beta: CPD kernel width, in units of the canonical
    model's RMS radius (1.0). lam: CPD smoothness weight λ (2.0). w: CPD outlier weight (0.0).
    tolerance / max_iterations: CPD stopping rule (1e-6 / 200). canonical_points: the canonical
    model is thinned to this many points by farthest-point sampling (500). training_points:
    each training cloud is thinned likewise (1500). standardize: unit variance per feature as
    the paper writes (False by default: on the generated glasses it spreads the variance over
    noisy, nearly static features, and single-view inference got worse; see docs/shape_space.md). random_state: PCA-EM start and point thinning (0).
    canonical: "given" (the canonical cloud as passed) or "mean" (a first CPD pass from it, then the
    dense, denoised mean shape of all training clouds as the canonical model; for sparse noisy scans,
    see :mod:`learning.canonical`). fit_warn_ratio: warn when a training cloud's CPD fit RMS exceeds
    this many times its point spacing (2.0).
    """

    latent_dim: int = 2
    features: str = "displacement"
    beta: float = 1.0
    lam: float = 2.0
    w: float = 0.0
    tolerance: float = 1e-6
    max_iterations: int = 200
    canonical_points: int = 500
    training_points: int = 1500
    standardize: bool = False
    random_state: int = 0
    canonical: str = "given"
    fit_warn_ratio: float = 2.0

    @classmethod
    def from_toml(cls, path) -> "ShapeSpaceConfig":
        """The config from a TOML file of its fields (unknown keys are an error)."""
        return config_from_toml(cls, path, ShapeSpaceError)


class ShapeSpaceWarning(UserWarning):
    """The fitted space represents some training instances poorly."""


def point_spacing(points: np.ndarray) -> float:
    """RMS distance from each point to its nearest other point of the same cloud [m]."""
    return float(np.sqrt(np.mean(cKDTree(points).query(points, k=2)[0][:, 1] ** 2)))


def farthest_point_subsample(points: np.ndarray, n: int, random_state=0) -> np.ndarray:
    """Indices (min(n, N),) of a farthest-point sample of ``points`` (N, D), from a seeded start."""
    N = len(points)
    if n >= N:
        return np.arange(N)
    idx = np.empty(n, dtype=np.int64)
    idx[0] = np.random.default_rng(random_state).integers(N)
    d2 = np.sum((points - points[idx[0]]) ** 2, axis=1)
    for i in range(1, n):
        idx[i] = int(np.argmax(d2))
        np.minimum(d2, np.sum((points - points[idx[i]]) ** 2, axis=1), out=d2)
    return idx


FEATURES = ("displacement", "coefficients")
#: Arrays of a saved space: ``<name>`` holds the fitted attribute ``<name>_`` ...
_OWN_ARRAYS = ("canonical", "canonical_dense", "G", "W", "latents", "w_mean", "w_basis", "f_mean", "f_scale",
               "fit_rms_m")
#: ... and these hold the PCA-EM's fitted attributes (array name -> PCAEM attribute).
_PCA_ARRAYS = {"components": "components_", "pca_mean": "mean_", "explained_variance": "explained_variance_",
               "explained_variance_ratio": "explained_variance_ratio_"}
_ARRAYS = _OWN_ARRAYS + tuple(_PCA_ARRAYS)


class ShapeSpace:
    """Shape space of one category.

    Fitted attributes: ``canonical_`` (M, 3) thinned canonical model, ``canonical_dense_`` (M0, 3)
    the canonical cloud as given, ``G_`` (M, M), ``beta_eff_m_``
    kernel width [m], ``W_`` (n, M, 3) training deformations, ``latents_`` (n, K), ``w_mean_``
    (M, 3) and ``w_basis_`` (K, M, 3) (``W(x) = w_mean_ + Σ x_k w_basis_[k]``), ``f_mean_`` /
    ``f_scale_`` (3M,) feature standardisation, ``pca_`` (:class:`PCAEM`), ``fit_rms_m_`` (n,) RMS
    distance from each deformed canonical point to its nearest training point, ``metadata_``.
    """

    def __init__(self, config: ShapeSpaceConfig | None = None):
        self.config = config or ShapeSpaceConfig()
        if self.config.features not in FEATURES:
            raise ShapeSpaceError(f"features must be one of {FEATURES}, got {self.config.features!r}")
        if self.config.canonical not in ("given", "mean"):
            raise ShapeSpaceError(f"canonical must be 'given' or 'mean', got {self.config.canonical!r}")

    # ------------------------------------------------------------------ fitting
    def fit(self, canonical, clouds, names=None, metadata: dict | None = None, progress: bool = False) -> "ShapeSpace":
        """Fit from the canonical cloud (M0, 3) and training clouds [(N_i, 3)]; returns self."""
        cfg = self.config
        canonical = as_points(canonical, "canonical model", dims=3, min_points=4)
        clouds = [as_points(c, f"training cloud {i}", dims=3, min_points=4) for i, c in enumerate(clouds)]
        if len(clouds) < cfg.latent_dim + 1:
            raise ShapeSpaceError(f"{len(clouds)} training clouds cannot span a {cfg.latent_dim}-dimensional latent "
                                  f"space; give at least {cfg.latent_dim + 1} clouds or lower latent_dim")
        thinned = [X[farthest_point_subsample(X, cfg.training_points, cfg.random_state)] for X in clouds]
        C = canonical[farthest_point_subsample(canonical, cfg.canonical_points, cfg.random_state)]
        cpd = NonRigidCPD(beta=cfg.beta, lam=cfg.lam, w=cfg.w, tolerance=cfg.tolerance,
                          max_iterations=cfg.max_iterations, normalize="moving")
        if cfg.canonical == "mean":  # a first pass from the given canonical, then its dense mean shape
            first = [cpd.register(X, C)[0] for X in self._progress(thinned, progress, "CPD pass 1 (mean shape)")]
            canonical = mean_shape(C, first, clouds)
            C = canonical[farthest_point_subsample(canonical, cfg.canonical_points, cfg.random_state)]
        Ws, rms, G, beta_eff = [], [], None, None
        for X in self._progress(thinned, progress, "CPD canonical -> training"):
            TY, T = cpd.register(X, C)
            Ws.append(T.W)
            G, beta_eff, self.kernel_cutoff_m_ = T.G, T.beta_eff, T.cutoff
            rms.append(float(np.sqrt(np.mean(cKDTree(X).query(TY)[0] ** 2))))
        G = G.toarray() if hasattr(G, "toarray") else G
        W = np.stack(Ws)  # (n, M, 3)
        self.canonical_, self.G_, self.beta_eff_m_, self.W_ = C, G, float(beta_eff), W
        self.canonical_dense_ = canonical
        flat = self._features(W)
        self.f_mean_ = flat.mean(axis=0)
        scale = flat.std(axis=0) if cfg.standardize else np.ones(flat.shape[1])
        self.f_scale_ = np.where(scale > 1e-9 * max(float(scale.max()), 1e-300), scale, 1.0)
        Z = (flat - self.f_mean_) / self.f_scale_
        self.pca_ = PCAEM(cfg.latent_dim, random_state=cfg.random_state).fit(Z)
        self.latents_ = self.pca_.transform(Z)
        # component k = Σ_i a_ki z_i  ->  A_k = Σ_i a_ki (W_i - W̄)
        a = np.linalg.lstsq(Z.T, self.pca_.components_.T, rcond=None)[0]  # (n, K)
        self.w_mean_ = W.mean(axis=0)
        self.w_basis_ = np.einsum("ik,imd->kmd", a, W - self.w_mean_)
        self.fit_rms_m_ = np.asarray(rms)
        self.fit_spacing_m_ = np.array([point_spacing(X) for X in thinned])
        self._check_fit_quality(names)
        self.metadata_ = {"names": list(names) if names is not None else [f"cloud_{i}" for i in range(len(clouds))],
                          **(metadata or {})}
        return self

    @staticmethod
    def _progress(items, progress: bool, desc: str):
        if not progress:
            return items
        return tqdm(items, desc=desc, unit="cloud")

    def _check_fit_quality(self, names) -> None:
        """Warn when the deformed canonical model misses a training cloud by more than
        ``fit_warn_ratio`` times that cloud's own point spacing (the space cannot represent it)."""
        bad = np.flatnonzero(self.fit_rms_m_ > self.config.fit_warn_ratio * self.fit_spacing_m_)
        if len(bad):
            names = names if names is not None else [f"cloud_{i}" for i in range(len(self.fit_rms_m_))]
            worst = ", ".join(f"{names[i]} {self.fit_rms_m_[i] * 1e3:.1f} mm (spacing {self.fit_spacing_m_[i] * 1e3:.1f} mm)"
                              for i in bad[:5])
            warnings.warn(f"the shape space fits {len(bad)} of {len(self.fit_rms_m_)} training clouds poorly (CPD fit "
                          f"RMS > {self.config.fit_warn_ratio:g} x point spacing): {worst}; try canonical='mean', a "
                          "smaller beta or lam (cross_validate_cpd)", ShapeSpaceWarning, stacklevel=3)

    # ------------------------------------------------------------------ the maps
    @property
    def latent_dim(self) -> int:
        self._require_fitted()
        return self.pca_.components_.shape[0]

    @property
    def explained_variance_(self) -> np.ndarray:
        self._require_fitted()
        return self.pca_.explained_variance_

    def with_latent_dim(self, k: int) -> "ShapeSpace":
        """A copy that keeps the first ``k`` principal components (PCA's subspaces are nested, so this is
        the space a fit with ``latent_dim=k`` gives, without running CPD again)."""
        self._require_fitted()
        if not 1 <= k <= self.latent_dim:
            raise ShapeSpaceError(f"can keep 1 to {self.latent_dim} latent coordinates, not {k}")
        out = ShapeSpace(replace(self.config, latent_dim=int(k)))
        out.__dict__.update({name: value for name, value in self.__dict__.items()  # caches that do not depend on k
                             if name != "config" and name != "_dense_basis"})
        pca = PCAEM(k, random_state=self.config.random_state)
        for attr in ("components_", "explained_variance_", "explained_variance_ratio_"):
            setattr(pca, attr, getattr(self.pca_, attr)[:k])
        pca.mean_, pca.n_features_in_ = self.pca_.mean_, self.pca_.n_features_in_
        out.pca_, out.latents_, out.w_basis_ = pca, self.latents_[:, :k], self.w_basis_[:k]
        return out

    def deformation(self, x) -> np.ndarray:
        """W(x): (M, 3) for a latent vector (K,), or (n, M, 3) for (n, K)."""
        x = self._latent(x)
        return self.w_mean_ + np.einsum("...k,kmd->...md", x, self.w_basis_)

    def shape(self, x) -> np.ndarray:
        """T(C, W(x)) = C + G W(x): (M, 3) for (K,), or (n, M, 3) for (n, K)."""
        W = self.deformation(x)
        return self.canonical_ + np.einsum("ij,...jd->...id", self.G_, W)

    def dense_shape(self, x) -> np.ndarray:
        """The deformation field applied to the full canonical cloud ``canonical_dense_`` (M0, 3):
        ``c + Σ_m exp(-|c - C_m|²/2β_eff²) W(x)_m``; (M0, 3) for (K,), (n, M0, 3) for (n, K)."""
        W = self.deformation(x)
        return self.canonical_dense_ + np.einsum("ij,...jd->...id", self._dense_kernel(), W)

    def dense_linear_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """(Z0 (M0, 3), B (K, M0, 3)) with ``dense_shape(x) = Z0 + Σ_k x_k B_k`` (cached: read-only arrays)."""
        self._require_fitted()
        if getattr(self, "_dense_basis", None) is None:
            Gd = self._dense_kernel()
            Z0, B = self.canonical_dense_ + Gd @ self.w_mean_, np.einsum("ij,kjd->kid", Gd, self.w_basis_)
            Z0.flags.writeable = B.flags.writeable = False
            self._dense_basis = (Z0, B)
        return self._dense_basis

    def dense_subsample(self, n: int) -> np.ndarray:
        """Indices of a farthest-point sample of ``n`` points of the dense mean shape (cached per n)."""
        cache = self.__dict__.setdefault("_dense_subsamples", {})
        if n not in cache:
            cache[n] = farthest_point_subsample(self.dense_linear_basis()[0], n, 0)
        return cache[n]

    def _dense_kernel(self) -> np.ndarray:
        """(M0, M) kernel between the dense and the thinned canonical points (cached)."""
        if getattr(self, "_G_dense", None) is None:
            cutoff = getattr(self, "kernel_cutoff_m_", None)  # the fit's truncation, if its kernel was sparse
            self._G_dense = (gaussian_kernel(self.canonical_dense_, self.canonical_, self.beta_eff_m_) if cutoff is None
                             else truncated_kernel(self.canonical_dense_, self.canonical_, self.beta_eff_m_,
                                                   cutoff).toarray())
        return self._G_dense

    def encode(self, W) -> np.ndarray:
        """Latent coordinates (K,) of a deformation W (M, 3), or (n, K) of (n, M, 3)."""
        self._require_fitted()
        W = np.asarray(W, dtype=float)
        if W.shape[-2:] != self.canonical_.shape:
            raise ShapeSpaceError(f"expected deformations of shape {self.canonical_.shape}, got {W.shape}")
        z = self.pca_.transform((self._features(W.reshape(-1, *self.canonical_.shape)) - self.f_mean_) / self.f_scale_)
        return z[0] if W.ndim == 2 else z

    def linear_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """(Z0 (M, 3), B (K, M, 3)) with ``shape(x) = Z0 + Σ_k x_k B_k``."""
        self._require_fitted()
        return self.canonical_ + self.G_ @ self.w_mean_, np.einsum("ij,kjd->kid", self.G_, self.w_basis_)

    def sample(self, n: int, random_state=None, std_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """New instances: latents (n, K) ~ N(0, diag(std_scale² explained_variance_)) and shapes (n, M, 3)."""
        x = np.random.default_rng(random_state).standard_normal((n, self.latent_dim))
        x *= std_scale * np.sqrt(self.explained_variance_)
        return x, self.shape(x)

    # ------------------------------------------------------------------ files
    def save(self, path) -> Path:
        """Write every fitted array and the metadata (JSON) to one ``.npz`` file; returns its path."""
        self._require_fitted()
        path = Path(path)
        meta = {"format": FORMAT, "config": asdict(self.config), "beta_eff_m": self.beta_eff_m_,
                "kernel_cutoff_m": getattr(self, "kernel_cutoff_m_", None), **self.metadata_}
        arrays = {name: getattr(self, f"{name}_") for name in _OWN_ARRAYS}
        arrays.update({name: getattr(self.pca_, attr) for name, attr in _PCA_ARRAYS.items()})
        with open(path, "wb") as f:
            np.savez_compressed(f, metadata=np.array(json.dumps(meta, default=_json_default)), **arrays)
        return path

    @classmethod
    def load(cls, path) -> "ShapeSpace":
        """A fitted shape space from :meth:`save`'s file; ``ShapeSpaceError`` if unreadable or inconsistent."""
        path = Path(path)
        try:
            return cls._load(path)
        except ShapeSpaceError:
            raise
        except (OSError, ValueError, EOFError, KeyError, TypeError, IndexError, AttributeError,
                zipfile.BadZipFile, zlib.error) as exc:  # a damaged or foreign archive
            raise ShapeSpaceError(f"{path}: cannot read it as a shape-space .npz file: "
                                  f"{type(exc).__name__}: {exc}") from None

    @classmethod
    def _load(cls, path: Path) -> "ShapeSpace":
        try:
            data = np.load(path, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise ValueError("it holds a single array, not a .npz archive")
            with data:
                arrays = {k: data[k] for k in data.files}
            meta = json.loads(str(arrays.get("metadata", "{}")))
        except (OSError, ValueError, EOFError) as exc:
            raise ShapeSpaceError(f"{path}: cannot read it as a shape-space .npz file: {exc}") from exc
        if missing := [k for k in _ARRAYS if k not in arrays]:
            raise ShapeSpaceError(f"{path}: not a shape-space file (missing {missing}); build one with "
                                  "'exograsp shapespace build'")
        if meta.get("format") != FORMAT:
            raise ShapeSpaceError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
        bad = [k for k, v in arrays.items() if v.dtype.kind in "fc" and not np.isfinite(v).all()]
        if bad:
            raise ShapeSpaceError(f"{path}: NaN or infinite values in {', '.join(sorted(bad))}; the file is corrupt, "
                                  "build the shape space again")
        M, K = arrays["canonical"].shape[0], arrays["components"].shape[0]
        if (arrays["G"].shape != (M, M) or arrays["components"].shape[1] != 3 * M
                or arrays["w_basis"].shape != (K, M, 3)):
            raise ShapeSpaceError(f"{path}: inconsistent array shapes (canonical {arrays['canonical'].shape}, "
                                  f"G {arrays['G'].shape}, components {arrays['components'].shape})")
        config = ShapeSpaceConfig(**meta.pop("config"))
        space = cls(config)
        pca = PCAEM(config.latent_dim, random_state=config.random_state)
        for name, attr in _PCA_ARRAYS.items():
            setattr(pca, attr, arrays[name])
        pca.n_features_in_ = 3 * M
        space.pca_, space.beta_eff_m_ = pca, float(meta.pop("beta_eff_m"))
        space.kernel_cutoff_m_ = meta.pop("kernel_cutoff_m", None)
        for name in _OWN_ARRAYS:
            setattr(space, f"{name}_", arrays[name])
        meta.pop("format")
        space.metadata_ = meta
        return space

    # ------------------------------------------------------------------ helpers
    def _features(self, W: np.ndarray) -> np.ndarray:
        """(n, 3M) PCA features of deformations (n, M, 3)."""
        F = np.einsum("ij,njd->nid", self.G_, W) if self.config.features == "displacement" else W
        return F.reshape(len(W), -1)

    def _require_fitted(self) -> None:
        if not hasattr(self, "pca_"):
            raise NotFittedError("this ShapeSpace is not fitted; call fit(canonical, clouds) or ShapeSpace.load(path)")

    def _latent(self, x) -> np.ndarray:
        self._require_fitted()
        x = np.asarray(x, dtype=float)
        if x.ndim not in (1, 2) or x.shape[-1] != self.latent_dim or not np.isfinite(x).all():
            raise ShapeSpaceError(f"expected finite latent vectors of length {self.latent_dim} (shape (K,) or "
                                  f"(n, K)), got shape {x.shape}")
        return x


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
