"""Grasp inference for a category (paper Sec. VI, Fig. 8), stage by stage and timed:

    observed cloud (N, 3) ──registration──► latent x (K,), pose (R, t), reconstructed model
                          ──GPs──────────► synergies s (l,) (posterior mean and std)
                          ──IK───────────► s' (the synergy IK's self-collision correction; pluggable)
                          ──────────────► channel targets q = q̄ + L s' (9,), clipped to the limits
                          ──grasp frame──► pre-grasp wrist pose (carried through x and (R, t))

A ``GraspModel`` bundles what a category needs (shape space, synergy space, grasp learner,
grasp frame, inference settings) and saves to / loads from one folder (``MODEL_DIR``)::

    shape_space.npz  synergies.npz  grasp_learner.npz  grasp_frame.json  model.json

The IK stage is a callable ``ik(synergy_space, s) -> (s_corrected, info dict)``;
:class:`SelfCollisionIK` is the paper's (``learning.synergy_ik``: only when ``q̄ + L s``
self-collides). Without one the synergies go through unchanged (``info["ik"] = "none"``).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hardware import svh
from learning.errors import LearningError
from learning.grasp_frame import GraspFrame
from learning.grasp_learner import GraspLearner
from learning.shape_inference import InferenceConfig, infer_shape
from learning.shape_space import ShapeSpace
from learning.synergies import SynergySpace
from learning.synergy_ik import IKConfig, SynergyIK

FORMAT = "exograsp.grasp_model/1"
STAGES = ("registration", "gp", "ik", "total")


@dataclass
class GraspPlan:
    """What inference returns for one view: latent ``x`` (K,), pose ``R`` (3, 3) / ``t`` (3,),
    ``model_m`` (M0, 3) the reconstructed object, ``s`` (l,) the GPs' synergies, ``s_std``
    (l,), ``s_final`` (l,) after IK, ``q_rad`` (9,) channel targets, ``wrist_pos_m`` (3,) /
    ``wrist_quat_wxyz`` (4,) pre-grasp pose, ``ik_info``, ``timings_s`` per stage."""

    x: np.ndarray
    R: np.ndarray
    t: np.ndarray
    model_m: np.ndarray
    s: np.ndarray
    s_std: np.ndarray
    s_final: np.ndarray
    q_rad: np.ndarray
    wrist_pos_m: np.ndarray
    wrist_quat_wxyz: np.ndarray
    ik_info: dict = field(default_factory=dict)
    timings_s: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready numbers (the reconstruction left out)."""
        return {"latent": self.x.tolist(), "yaw_rad": float(np.arctan2(self.R[1, 0], self.R[0, 0])),
                "t_m": self.t.tolist(), "synergies": self.s.tolist(), "synergy_std": self.s_std.tolist(),
                "synergies_final": self.s_final.tolist(), "channel_targets_rad": self.q_rad.tolist(),
                "channel_names": list(svh.CHANNEL_NAMES), "wrist_pos_m": self.wrist_pos_m.tolist(),
                "wrist_quat_wxyz": self.wrist_quat_wxyz.tolist(), "ik": self.ik_info,
                "timings_s": self.timings_s}


class SelfCollisionIK:
    """The IK stage: the synergies unchanged when their posture keeps every checked link pair
    ``margin_m`` apart, else ``SynergyIK.solve`` (nearest collision-free synergies). ``info``:
    ``corrected``, ``min_distance_m`` before, and when corrected ``converged`` (``failed`` if
    not), ``min_distance_m_after``, ``restarts``. One solver per synergy space, kept."""

    def __init__(self, config=None):
        self.config = config
        self._solvers: dict[int, object] = {}

    def __call__(self, space, s) -> tuple[np.ndarray, dict]:

        ik = self._solvers.get(id(space))
        if ik is None:
            ik = self._solvers[id(space)] = SynergyIK(space, self.config or IKConfig())
        s = np.asarray(s, float)
        d0 = float(ik.collision.distances(space.inverse_transform(s)).min())
        if d0 >= ik.config.margin_m:
            return s.copy(), {"ik": "synergy_ik", "corrected": False, "min_distance_m": d0}
        res = ik.solve(s)
        info = {"ik": "synergy_ik", "corrected": True, "min_distance_m": d0, "converged": bool(res.converged),
                "failed": not res.converged, "min_distance_m_after": float(res.min_distance_m),
                "restarts": int(res.restarts)}
        return np.asarray(res.s, float), info


@dataclass
class GraspModel:
    """A category's grasp model (see the module docstring)."""

    category: str
    shape_space: ShapeSpace
    synergy_space: SynergySpace
    learner: GraspLearner
    frame: GraspFrame
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    metadata: dict = field(default_factory=dict)

    def infer(self, observed_m, table_z_m: float | None = None, ik=None, s_override=None) -> GraspPlan:
        """The grasp for one observed cloud (N, 3) [m, z up]; ``table_z_m`` the table plane's
        height when known. ``s_override`` (l,) replaces the GPs' synergies (for ablations)."""
        t0 = time.perf_counter()
        reg = infer_shape(self.shape_space, observed_m, self.inference, table_z_m=table_z_m)
        t1 = time.perf_counter()
        s, s_std = self.learner.predict(reg.x[None, :], return_std=True)
        s, s_std = s[0], s_std[0]
        if s_override is not None:
            s = np.asarray(s_override, float)
        t2 = time.perf_counter()
        s_final, info = (s.copy(), {"ik": "none"}) if ik is None else ik(self.synergy_space, s)
        q = self.channel_targets(s_final)
        t3 = time.perf_counter()
        wrist, quat = self.frame.wrist_pose(self.shape_space, reg.x, reg.R, reg.t)
        timings = {"registration": t1 - t0, "gp": t2 - t1, "ik": t3 - t2, "total": time.perf_counter() - t0}
        return GraspPlan(reg.x, reg.R, reg.t, reg.model_m, s, s_std, np.asarray(s_final, float), q, wrist, quat,
                         dict(info), timings)

    def channel_targets(self, s) -> np.ndarray:
        """Channel targets (9,) [rad] of synergies (l,): ``q̄ + L s`` clipped to the channel limits."""
        q = self.synergy_space.inverse_transform(np.asarray(s, float))
        return np.clip(q, svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)

    def mean_synergies(self) -> np.ndarray:
        """The category's mean grasp: the mean of the training synergies (l,)."""
        return self.learner.S_train_.mean(axis=0)

    def nearest_synergies(self, x) -> np.ndarray:
        """The training grasp whose shape descriptor is nearest to ``x`` (latent distance)."""
        d = np.linalg.norm(self.learner.X_train_ - np.asarray(x, float), axis=1)
        return self.learner.S_train_[int(np.argmin(d))].copy()

    # ------------------------------------------------------------------ files
    def save(self, folder) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.shape_space.save(folder / "shape_space.npz")
        self.synergy_space.save(folder / "synergies.npz")
        self.learner.save(folder / "grasp_learner.npz")
        self.frame.save(folder / "grasp_frame.json")
        (folder / "model.json").write_text(json.dumps({"format": FORMAT, "category": self.category,
                                                       "inference": asdict(self.inference),
                                                       "metadata": self.metadata}, indent=2, default=str))
        return folder

    @classmethod
    def load(cls, folder) -> "GraspModel":
        """A model from :meth:`save`'s folder; ``LearningError`` naming what is missing."""
        folder = Path(folder)
        if not folder.is_dir():
            raise LearningError(f"model folder {folder} does not exist; build one with 'exograsp experiment --out DIR' "
                                "(it writes DIR/models/<category>)")
        needed = ("model.json", "shape_space.npz", "synergies.npz", "grasp_learner.npz", "grasp_frame.json")
        if missing := [n for n in needed if not (folder / n).is_file()]:
            raise LearningError(f"model folder {folder} lacks {', '.join(missing)}")
        try:
            meta = json.loads((folder / "model.json").read_text())
        except ValueError as exc:
            raise LearningError(f"{folder / 'model.json'}: not JSON ({exc})") from exc
        if meta.get("format") != FORMAT:
            raise LearningError(f"{folder / 'model.json'}: format {meta.get('format')!r}, expected {FORMAT!r}")
        return cls(meta["category"], ShapeSpace.load(folder / "shape_space.npz"),
                   SynergySpace.load(folder / "synergies.npz"), GraspLearner.load(folder / "grasp_learner.npz"),
                   GraspFrame.load(folder / "grasp_frame.json"), InferenceConfig(**meta.get("inference", {})),
                   meta.get("metadata", {}))
