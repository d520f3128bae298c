"""Grasp inference for a category (paper Sec. VI, Fig. 8), stage by stage and timed:

    observed cloud (N, 3) ──registration──► latent x (K,), pose (R, t), reconstructed model
                          ──GPs──────────► synergies s (l,) (posterior mean and std)
                          ──IK───────────► s' (the synergy IK's self-collision correction; pluggable)
                          ──────────────► channel targets q = q̄ + L s' (9,), clipped to the limits
                          ──grasp frame──► pre-grasp wrist pose (carried through x and (R, t))

A ``GraspModel`` bundles what a category needs (shape space, synergy space, its grasp types
each with GPs and grasp frame (``learning.grasp_types``), the type selector when there are
several, inference settings) and saves to / loads from one folder (``MODEL_DIR``)::

    shape_space.npz  synergies.npz  model.json  [type_selector.npz]
    types/<name>/grasp_learner.npz  types/<name>/grasp_frame.json

With several types, the selector picks one from the latent before the GPs (stage "gp").
A folder of the first format (one grasp: ``grasp_learner.npz`` and ``grasp_frame.json`` at
its top) loads as a model with one type, "grasp".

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
from learning.grasp_types import GraspType, TypeSelector
from learning.shape_inference import InferenceConfig, infer_shape
from learning.shape_space import ShapeSpace
from learning.synergies import SynergySpace
from learning.synergy_ik import IKConfig, SynergyIK

FORMAT = "exograsp.grasp_model/2"
LEGACY_FORMAT = "exograsp.grasp_model/1"
STAGES = ("registration", "gp", "ik", "total")


@dataclass
class GraspPlan:
    """What inference returns for one view: latent ``x`` (K,), pose ``R`` (3, 3) / ``t`` (3,),
    ``model_m`` (M0, 3) the reconstructed object, ``s`` (l,) the GPs' synergies, ``s_std``
    (l,), ``s_final`` (l,) after IK, ``q_rad`` (9,) channel targets, ``wrist_pos_m`` (3,) /
    ``wrist_quat_wxyz`` (4,) pre-grasp pose, ``ik_info``, ``timings_s`` per stage,
    ``grasp_type`` the chosen type's name and ``press`` its execution (see ``GraspType``)."""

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
    grasp_type: str = ""
    press: bool = True

    def summary(self) -> dict:
        """JSON-ready numbers (the reconstruction left out)."""
        return {"latent": self.x.tolist(), "yaw_rad": float(np.arctan2(self.R[1, 0], self.R[0, 0])),
                "t_m": self.t.tolist(), "synergies": self.s.tolist(), "synergy_std": self.s_std.tolist(),
                "synergies_final": self.s_final.tolist(), "channel_targets_rad": self.q_rad.tolist(),
                "channel_names": list(svh.CHANNEL_NAMES), "wrist_pos_m": self.wrist_pos_m.tolist(),
                "wrist_quat_wxyz": self.wrist_quat_wxyz.tolist(), "ik": self.ik_info,
                "grasp_type": self.grasp_type, "press": self.press, "timings_s": self.timings_s}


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
    """A category's grasp model (see the module docstring); ``types`` in the demonstrator's
    order of preference, ``selector`` None with one type."""

    category: str
    shape_space: ShapeSpace
    synergy_space: SynergySpace
    types: tuple[GraspType, ...]
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    metadata: dict = field(default_factory=dict)
    selector: TypeSelector | None = None

    def __post_init__(self):
        self.types = tuple(self.types)
        if not self.types:
            raise LearningError("a GraspModel needs at least one grasp type")
        if len(self.types) > 1 and self.selector is None:
            raise LearningError(f"{len(self.types)} grasp types need a TypeSelector")

    def grasp_type(self, name: str | None = None) -> GraspType:
        """The type called ``name`` (default: the first)."""
        if name is None:
            return self.types[0]
        for t in self.types:
            if t.name == name:
                return t
        raise LearningError(f"no grasp type {name!r}; this model has {', '.join(t.name for t in self.types)}")

    def choose_type(self, x) -> GraspType:
        """The type for latent ``x`` (K,): the selector's choice, or the only one."""
        return self.types[0] if self.selector is None else self.grasp_type(self.selector.predict(x))

    def infer(self, observed_m, table_z_m: float | None = None, ik=None, s_override=None) -> GraspPlan:
        """The grasp for one observed cloud (N, 3) [m, z up]; ``table_z_m`` the table plane's
        height when known. ``s_override`` (l,) replaces the GPs' synergies (for ablations)."""
        t0 = time.perf_counter()
        reg = infer_shape(self.shape_space, observed_m, self.inference, table_z_m=table_z_m)
        t1 = time.perf_counter()
        kind = self.choose_type(reg.x)
        s, s_std = kind.learner.predict(reg.x[None, :], return_std=True)
        s, s_std = s[0], s_std[0]
        if s_override is not None:
            s = np.asarray(s_override, float)
        t2 = time.perf_counter()
        s_final, info = (s.copy(), {"ik": "none"}) if ik is None else ik(self.synergy_space, s)
        q = self.channel_targets(s_final)
        t3 = time.perf_counter()
        wrist, quat = kind.frame.wrist_pose(self.shape_space, reg.x, reg.R, reg.t)
        timings = {"registration": t1 - t0, "gp": t2 - t1, "ik": t3 - t2, "total": time.perf_counter() - t0}
        return GraspPlan(reg.x, reg.R, reg.t, reg.model_m, s, s_std, np.asarray(s_final, float), q, wrist, quat,
                         dict(info), timings, kind.name, kind.press)

    def channel_targets(self, s) -> np.ndarray:
        """Channel targets (9,) [rad] of synergies (l,): ``q̄ + L s`` clipped to the channel limits."""
        q = self.synergy_space.inverse_transform(np.asarray(s, float))
        return np.clip(q, svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)

    def mean_synergies(self, grasp_type: str | None = None) -> np.ndarray:
        """A type's mean grasp: the mean of its training synergies (l,) (default: the first type)."""
        return self.grasp_type(grasp_type).mean_synergies()

    def nearest_synergies(self, x, grasp_type: str | None = None) -> np.ndarray:
        """A type's training grasp whose shape descriptor is nearest to ``x`` (latent distance)."""
        return self.grasp_type(grasp_type).nearest_synergies(x)

    # ------------------------------------------------------------------ files
    def save(self, folder) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        self.shape_space.save(folder / "shape_space.npz")
        self.synergy_space.save(folder / "synergies.npz")
        for t in self.types:
            (folder / "types" / t.name).mkdir(parents=True, exist_ok=True)
            t.learner.save(folder / "types" / t.name / "grasp_learner.npz")
            t.frame.save(folder / "types" / t.name / "grasp_frame.json")
        if self.selector is not None:
            self.selector.save(folder / "type_selector.npz")
        (folder / "model.json").write_text(json.dumps({"format": FORMAT, "category": self.category,
                                                       "types": [{"name": t.name, "press": t.press} for t in self.types],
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
        _require(folder, ("model.json", "shape_space.npz", "synergies.npz"))
        try:
            meta = json.loads((folder / "model.json").read_text())
        except ValueError as exc:
            raise LearningError(f"{folder / 'model.json'}: not JSON ({exc})") from exc
        if meta.get("format") == LEGACY_FORMAT:  # one grasp, its files at the top
            _require(folder, ("grasp_learner.npz", "grasp_frame.json"))
            types = (GraspType("grasp", GraspLearner.load(folder / "grasp_learner.npz"),
                               GraspFrame.load(folder / "grasp_frame.json")),)
            selector = None
        elif meta.get("format") == FORMAT:
            try:
                specs = [(str(t["name"]), bool(t.get("press", True))) for t in meta["types"]]
            except (KeyError, TypeError) as exc:
                raise LearningError(f"{folder / 'model.json'}: no valid 'types' list ({exc})") from exc
            _require(folder, [f"types/{n}/{f}" for n, _ in specs for f in ("grasp_learner.npz", "grasp_frame.json")]
                     + (["type_selector.npz"] if len(specs) > 1 else []))
            types = tuple(GraspType(n, GraspLearner.load(folder / "types" / n / "grasp_learner.npz"),
                                    GraspFrame.load(folder / "types" / n / "grasp_frame.json"), press)
                          for n, press in specs)
            selector = TypeSelector.load(folder / "type_selector.npz") if len(types) > 1 else None
        else:
            raise LearningError(f"{folder / 'model.json'}: format {meta.get('format')!r}, expected {FORMAT!r}")
        return cls(meta["category"], ShapeSpace.load(folder / "shape_space.npz"),
                   SynergySpace.load(folder / "synergies.npz"), types, InferenceConfig(**meta.get("inference", {})),
                   meta.get("metadata", {}), selector)


def _require(folder: Path, names) -> None:
    if missing := [n for n in names if not (folder / n).is_file()]:
        raise LearningError(f"model folder {folder} lacks {', '.join(missing)}")
