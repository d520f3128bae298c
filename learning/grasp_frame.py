"""The pre-grasp wrist pose, defined once on the canonical model and carried by registration.

An anchor point ``a_c`` (3,) is fixed on the canonical model: the top or the bottom centre of
its dense cloud, whichever the demonstrated wrists keep the steadier offset from (least total
variance of ``wrist_i - a(x_i)``: a palm on the object follows its top, fingertips that reach
down around a small ball from a fixed height follow the table it stands on). The shape
space's deformation field moves it with the instance's latent ``x``
(the same field that moves every canonical point, ``learning.shape_space``)::

    a(x) = a_c + Σ_m exp(-|a_c - C_m|² / 2β²) W(x)_m                     (object frame)

and the inferred pose (R, t) puts it in the world: ``R a(x) + t``. The wrist's offset ``d``
(3,) from the anchor, in the object frame, is fitted to the demonstrations' ``wrist_i -
a(x_i)`` (each demonstrated object stood at the table origin, ``x_i`` its inferred latent):
their mean, or an affine function of the latent ``d(x) = d_0 + D (x - x̄)`` (least squares)
where that predicts a left-out demonstration better (leave-one-out squared error, the
anchor chosen by the same score): an operator who holds the fingertips lower for a larger
ball is followed. The pre-grasp pose of a new instance is then

    p_wrist = R (a(x) + d(x) + [0, 0, standoff_m]) + t,    R_wrist = R R_demo

(``standoff_m`` lifts it clear of the object before the hand moves in until contact), so
the approach follows the instance's size and the object's yaw.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from learning.cpd import gaussian_kernel
from learning.errors import LearningError


ANCHORS = ("top", "bottom")
#: An affine offset is taken over the constant one where its leave-one-out error is below this share of the constant's.
AFFINE_GAIN = 0.9
#: The pre-grasp pose's default height above the grasp pose [m].
STANDOFF_M = 0.02


def canonical_anchor_m(space, where: str = "top") -> np.ndarray:
    """An anchor on a fitted ``ShapeSpace``'s canonical model: its top (or bottom) centre (3,) [m]."""
    if where not in ANCHORS:
        raise LearningError(f"anchor must be one of {', '.join(ANCHORS)}, got {where!r}")
    C = space.canonical_dense_
    return np.array([*C[:, :2].mean(axis=0), C[:, 2].max() if where == "top" else C[:, 2].min()])


def carried_anchor_m(space, x, anchor_m=None) -> np.ndarray:
    """``a(x)`` (3,) in the object frame: the anchor moved by the deformation field of latent ``x``."""
    a = canonical_anchor_m(space) if anchor_m is None else np.asarray(anchor_m, float)
    k = gaussian_kernel(a[None, :], space.canonical_, space.beta_eff_m_)  # (1, M)
    return a + (k @ space.deformation(np.asarray(x, float)))[0]


def quat_to_matrix(q_wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(q_wxyz, float) / np.linalg.norm(q_wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q, float)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)


@dataclass(frozen=True)
class GraspFrame:
    """anchor_m (3,) on the canonical model; offset_m (3,) wrist minus carried anchor (object
    frame) at the latent ``latent_mean``; ``offset_per_latent_m`` (3, K) its change per unit
    of latent (empty: a constant offset); quat_wxyz (4,) the demonstrations' wrist
    orientation; standoff_m (0.02)."""

    anchor_m: tuple[float, float, float]
    offset_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    standoff_m: float = STANDOFF_M
    offset_per_latent_m: tuple[tuple[float, ...], ...] = ()
    latent_mean: tuple[float, ...] = ()

    @classmethod
    def from_demonstrations(cls, space, latents, wrist_pos_m, quat_wxyz, standoff_m: float = STANDOFF_M) -> "GraspFrame":
        """From demonstrated wrist positions (n, 3) (object frame) and the objects' latents (n, K):
        the anchor and offset model (constant or affine in x) of least leave-one-out squared
        error (ties: the top, the constant)."""
        latents, wrist = np.atleast_2d(latents), np.atleast_2d(np.asarray(wrist_pos_m, float))
        if len(latents) != len(wrist) or len(wrist) == 0:
            raise LearningError(f"one latent per demonstrated wrist position, got {len(latents)} and {len(wrist)}")
        x_mean = latents.mean(axis=0)
        designs = {"constant": np.ones((len(latents), 1)),
                   "affine": np.column_stack([np.ones(len(latents)), latents - x_mean])}
        anchors = {where: canonical_anchor_m(space, where) for where in ANCHORS}
        offsets = {where: wrist - np.stack([carried_anchor_m(space, x, a) for x in latents])
                   for where, a in anchors.items()}
        best = None  # (leave-one-out error, anchor, kind, B)
        for kind, X in designs.items():  # the constant first: an affine offset must beat it clearly
            for where in ANCHORS:
                fitted = _loo_least_squares(X, offsets[where])
                if fitted is None:
                    continue
                bar = np.inf if best is None else best[0] * (AFFINE_GAIN if kind != best[2] else 1.0) - 1e-12
                if fitted[0] < bar:
                    best = (fitted[0], anchors[where], kind, fitted[1])
        _, anchor, kind, B = best
        slope = tuple(tuple(float(v) for v in row) for row in B[1:].T) if kind == "affine" else ()
        return cls(tuple(float(v) for v in anchor), tuple(float(v) for v in B[0]), tuple(float(v) for v in quat_wxyz),
                   standoff_m, slope, tuple(float(v) for v in x_mean) if slope else ())

    def offset_at(self, x) -> np.ndarray:
        """The wrist's offset from the carried anchor for latent ``x``: ``d_0 + D (x - x̄)`` (3,)."""
        d = np.asarray(self.offset_m, float)
        if self.offset_per_latent_m:
            d = d + np.asarray(self.offset_per_latent_m) @ (np.atleast_1d(np.asarray(x, float)) - self.latent_mean)
        return d

    def wrist_pose(self, space, x, R=None, t=None) -> tuple[np.ndarray, np.ndarray]:
        """Pre-grasp wrist (position (3,) [m], quaternion (4,) w x y z) in the view's frame for
        the latent ``x`` and the object pose ``R`` (3, 3), ``t`` (3,) (default: identity)."""
        local = carried_anchor_m(space, x, self.anchor_m) + self.offset_at(x) + [0.0, 0.0, self.standoff_m]
        R = np.eye(3) if R is None else np.asarray(R, float)
        t = np.zeros(3) if t is None else np.asarray(t, float)
        return R @ local + t, matrix_to_quat(R @ quat_to_matrix(self.quat_wxyz))

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(asdict(self), indent=2))
        return path

    @classmethod
    def load(cls, path) -> "GraspFrame":
        try:
            data = json.loads(Path(path).read_text())
            return cls(tuple(data["anchor_m"]), tuple(data["offset_m"]), tuple(data["quat_wxyz"]),
                       float(data.get("standoff_m", STANDOFF_M)),
                       tuple(tuple(float(v) for v in row) for row in data.get("offset_per_latent_m", ())),
                       tuple(float(v) for v in data.get("latent_mean", ())))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise LearningError(f"{path}: not a grasp frame written by GraspFrame.save ({exc})") from exc


def _loo_least_squares(X: np.ndarray, Y: np.ndarray) -> tuple[float, np.ndarray] | None:
    """Least squares ``Y ≈ X B`` ((n, p), (n, 3)): (the leave-one-out squared error summed over
    the rows and columns, ``e_i / (1 - h_ii)`` with the hat matrix's diagonal, and ``B`` (p, 3));
    None where a left-out row is not predictable (n <= p or some ``h_ii`` = 1)."""
    n, p = X.shape
    if n <= p or np.linalg.matrix_rank(X) < p:
        return None
    B, *_ = np.linalg.lstsq(X, Y, rcond=None)
    h = np.einsum("ij,ji->i", X, np.linalg.pinv(X))
    if np.any(h > 1.0 - 1e-9):
        return None
    loo = (Y - X @ B) / (1.0 - h)[:, None]
    return float((loo ** 2).sum()), B
