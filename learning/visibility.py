"""Free space of a single view, and the yaw search that uses it (registration of objects with parts).

A depth camera at ``eye_m`` sees, along each ray ``u = (p - eye) / |p - eye|``, the first surface.
A model point ``y`` (depth ``d = |y - eye|``) placed by a pose hypothesis is

* *supported* when an observed point lies on its ray (within ``ray_rad``) at depth ``d ± depth_m``;
* *occluded* when an observed point lies on its ray closer than ``d - depth_m``;
* *in free space* otherwise: its ray met nothing (the table, removed by the segmentation, or the
  background) or only farther surfaces, so the camera would have seen it. Points lower than
  ``table_margin_m`` above the table are never counted (the segmentation crops them).

CPD's likelihood explains the observed points by the model and never penalises model points the
camera should have seen: a mug whose handle is hidden behind its body fits equally well at any
yaw, including those that put the handle in plain view. :func:`best_yaw` sweeps the yaw about the
object's vertical axis and scores each hypothesis by

    score(φ) = mean_n min(|O_n - y(φ)|², c²) / c²  +  λ · (fraction of model points in free space)

(the truncated data term: how well the view is explained; ``c`` the truncation distance), then
smooths the score circularly (weights ¼ ½ ¼) so that among equally good hypotheses (a hidden
handle anywhere in the occluded sector) the middle one wins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class FreeSpaceConfig:
    """ray_rad: angular radius of a ray [rad] (0.012: a few pixels of the virtual camera at 0.8 m,
    wider than its dropout holes); depth_m: depth tolerance [m] (0.01); table_margin_m: points this
    close to the table are not judged (0.01); truncation_m: c of the data term (0.01); weight: λ (1.0);
    n_yaw: hypotheses over the full turn (24)."""

    ray_rad: float = 0.012
    depth_m: float = 0.01
    table_margin_m: float = 0.01
    truncation_m: float = 0.01
    weight: float = 1.0
    n_yaw: int = 24


class FreeSpace:
    """The free space of one view ``observed_m`` (N, 3) seen from ``eye_m`` (3,)."""

    def __init__(self, observed_m, eye_m, table_z_m: float | None = None, config: FreeSpaceConfig | None = None):
        self.config = config or FreeSpaceConfig()
        self.O = np.asarray(observed_m, float)
        self.eye = np.asarray(eye_m, float)
        rel = self.O - self.eye
        self.depth = np.linalg.norm(rel, axis=1)
        self.tree = cKDTree(rel / self.depth[:, None])
        self.data_tree = cKDTree(self.O)
        self.table_z = float(self.O[:, 2].min()) if table_z_m is None else float(table_z_m)

    def in_free_space(self, points_m) -> np.ndarray:
        """(M,) bool: which points the camera would have seen but did not (see the module docstring)."""
        c = self.config
        Y = np.asarray(points_m, float)
        rel = Y - self.eye
        d = np.linalg.norm(rel, axis=1)
        chord = 2.0 * np.sin(c.ray_rad / 2.0)
        pairs = cKDTree(rel / d[:, None]).sparse_distance_matrix(self.tree, chord, output_type="ndarray")
        i, j = pairs["i"], pairs["j"]
        seen = np.zeros(len(Y), bool)  # a surface on the ray at or before the point: supported or occluded
        seen[i[self.depth[j] <= d[i] + c.depth_m]] = True
        free = ~seen & (Y[:, 2] >= self.table_z + c.table_margin_m)
        return free

    def score(self, points_m) -> float:
        """Truncated data term + λ · free-space fraction of a hypothesis's model points (M, 3)."""
        c = self.config
        dist, _ = cKDTree(points_m).query(self.O)
        data = float(np.mean(np.minimum(dist, c.truncation_m) ** 2)) / c.truncation_m**2
        return data + c.weight * float(np.mean(self.in_free_space(points_m)))


def yaw_matrix(phi: float) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def best_yaw(free: FreeSpace, local_m, R, t) -> tuple[float, np.ndarray]:
    """(φ* [rad], smoothed scores (n_yaw,)): the extra yaw about the object's vertical axis through
    ``t`` that best explains the view and its free space, for the model points ``local_m`` (M, 3)
    (object frame) placed by ``R``, ``t``. φ = 0 (the pose as given) is the first hypothesis."""
    phis = np.arange(free.config.n_yaw) * 2.0 * np.pi / free.config.n_yaw
    raw = np.array([free.score(local_m @ (yaw_matrix(p) @ R).T + t) for p in phis])
    smooth = 0.5 * raw + 0.25 * (np.roll(raw, 1) + np.roll(raw, -1))
    k = int(np.argmin(smooth))
    return float(phis[k]), smooth
