"""A test category of sparse, non-uniform, noisy scans, and half views of its instances.

Real scans of a category are nothing like the generated model clouds: a few hundred points
per instance, denser on the side the scanner saw best, holes where it saw nothing, millimetres
of noise. :func:`sparse_scan` turns a ray-cast model cloud (:func:`learning.categories.
generate_instances`, 5 mm voxels, all sides) into such a scan:

* non-uniform density: each point kept with probability ∝ ``exp(κ u·(p - c)/r)`` (u a random
  horizontal direction, r the cloud's RMS radius, κ = ``density_contrast``);
* dropout: every point within ``hole_radius_m`` of ``n_holes`` random surface points removed;
* ``n_points`` drawn without replacement from the rest (a random count in the given range);
* sensor noise: isotropic Gaussian of ``noise_m``.

:func:`half_views` cuts a full scan into its four halves along the horizontal axes
(``x < c_x``, ``x > c_x``, ``y < c_y``, ``y > c_y``): what a camera on that side sees of the near
half. Everything is in the object's frame (z up, the bottom on the table at z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from learning.categories import generate_instances
from learning.shape_inference import chamfer_distance


@dataclass(frozen=True)
class ScanConfig:
    """n_points: (min, max) points per scan ((250, 450)). noise_m: sensor noise std (0.0015).
    density_contrast: κ of the one-sided density (1.5). n_holes / hole_radius_m: dropout (2 / 0.012)."""

    n_points: tuple[int, int] = (250, 450)
    noise_m: float = 0.0015
    density_contrast: float = 1.5
    n_holes: int = 2
    hole_radius_m: float = 0.012


def sparse_scan(cloud: np.ndarray, rng: np.random.Generator, config: ScanConfig | None = None) -> np.ndarray:
    """A sparse, non-uniform, noisy scan (n, 3) of a model cloud (N, 3) [m]."""
    cfg = config or ScanConfig()
    c = cloud.mean(axis=0)
    r = float(np.sqrt(np.mean(np.sum((cloud - c) ** 2, axis=1))))
    angle = rng.uniform(0, 2 * np.pi)
    u = np.array([np.cos(angle), np.sin(angle), 0.0])
    keep = np.ones(len(cloud), dtype=bool)
    for centre in cloud[rng.choice(len(cloud), cfg.n_holes, replace=False)]:
        keep &= np.sum((cloud - centre) ** 2, axis=1) > cfg.hole_radius_m**2
    idx = np.flatnonzero(keep)
    weight = np.exp(cfg.density_contrast * ((cloud[idx] - c) @ u) / r)
    n = min(int(rng.integers(cfg.n_points[0], cfg.n_points[1] + 1)), len(idx))
    chosen = rng.choice(idx, n, replace=False, p=weight / weight.sum())
    return cloud[chosen] + rng.normal(0.0, cfg.noise_m, (n, 3))


def half_views(scan: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The four horizontal halves of a scan: [("-x", points), ("+x", ...), ("-y", ...), ("+y", ...)]."""
    c = scan.mean(axis=0)
    return [(f"{sign}{'xy'[axis]}", scan[(scan[:, axis] - c[axis]) * (1 if sign == "+" else -1) > 0])
            for axis in (0, 1) for sign in "-+"]


def scan_category(n_train: int = 10, n_test: int = 3, random_state: int = 0, config: ScanConfig | None = None,
                  category: str = "glass") -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(training scans, test scans) of generated instances of ``category`` (independent streams)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(random_state), 7]))
    _, train = generate_instances(category, n_train, random_state, 0)
    _, test = generate_instances(category, n_test, random_state, 1)
    return [sparse_scan(c, rng, config) for c in train], [sparse_scan(c, rng, config) for c in test]


def hindsight_best(train: list[np.ndarray], truth: np.ndarray) -> tuple[int, float]:
    """(index, Chamfer [m]) of the training scan closest to ``truth``, both in the object frame."""
    d = [chamfer_distance(t, truth) for t in train]
    return int(np.argmin(d)), float(np.min(d))
