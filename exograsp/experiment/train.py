"""Training a category's grasp model from scratch (paper Fig. 7).

1. generate the training instances (``learning.categories``) and build the shape space from
   their model clouds (CPD of the canonical model onto each, PCA-EM);
2. demonstrate a grasp of every training object through the lockstep teleop loop, recorded
   and exported (``exograsp.experiment.demos``);
3. observe each demonstrated object once (virtual depth camera, tabletop segmentation) and
   register the view in the shape space: its shape descriptor ``x_i``;
4. synergies ``s_i = Lᵀ (q_i − q̄)`` of the demonstrated postures (``SynergySpace``, fitted on
   the demonstrations given to :func:`fit_synergy_space`);
5. per grasp type (``demos.GRASP_TYPES``) the GPs on (x_i, s_i) and the grasp frame from the
   demonstrated wrist poses; with several types, the selector learned from (x_i, type_i).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from exograsp.experiment.demos import GRASP_TYPES, Demonstration, demonstrate
from exograsp.experiment.errors import ExperimentError
from learning.categories import canonical_model, generate_instances
from learning.grasp_frame import GraspFrame
from learning.grasp_inference import GraspModel
from learning.grasp_learner import GraspLearner
from learning.grasp_types import GraspType, TypeSelector
from learning.perception import observed_cloud
from learning.shape_inference import InferenceConfig, infer_shape
from learning.shape_space import ShapeSpace, ShapeSpaceConfig
from learning.synergies import SynergySpace
from sim_backend.scene import palm_down_quat_wxyz

#: Latent dimensions of each category's shape space.
LATENT_DIM = {"sphere": 1, "glass": 2, "mug": 2}
#: The training design's spread per category (``generate_instances``; 1 where not named): the
#: spheres' grasp type changes at the category's small end (``demos.GRASP_TYPES``), so their
#: training set reaches 1.5x further into the tails, small balls included.
TRAINING_SPREAD = {"sphere": 1.5}
#: The table top of the MuJoCo scene [m]; the camera's world has its table at z = 0.
SCENE_TABLE_Z_M = 0.4
#: Categories whose yaw a part decides (a mug's handle): registration sweeps the yaw and
#: judges each hypothesis by the view's free space too (``learning.visibility``).
YAW_SEARCH = ("mug",)


def inference_config(category: str, camera) -> InferenceConfig:
    """The registration settings of a category seen by ``camera`` (a ``DepthCamera``): the
    defaults, plus the yaw search with the camera's position for :data:`YAW_SEARCH`."""
    if category in YAW_SEARCH:
        return InferenceConfig(yaw_search=True, camera_eye_m=tuple(float(v) for v in camera.config.eye_m))
    return InferenceConfig()


@dataclass
class CategoryData:
    """What training produced for one category."""

    category: str
    objects: list
    space: ShapeSpace
    demos: list[Demonstration]
    latents: np.ndarray  # (n_demos, K)
    clouds: list[np.ndarray]  # observed views of the demonstrated objects
    inference: InferenceConfig = field(default_factory=InferenceConfig)


def observe(obj, camera, xy_m=(0.0, 0.0), yaw_rad: float = 0.0, random_state=0) -> np.ndarray:
    """One noisy partial view of ``obj`` standing on the camera's table (z = 0), segmented: (N, 3)."""

    frame = camera.render(obj, object_xy_m=xy_m, yaw_rad=yaw_rad, random_state=random_state)
    return observed_cloud(frame, random_state=random_state)


def build_shape_space(category: str, n_train: int, seed: int, quick: bool, progress: bool,
                      design: str = "stratified"):
    """(training objects, fitted ShapeSpace) of a category; ``design``: how the training
    objects are drawn (``learning.categories.generate_instances``)."""

    objects, clouds = generate_instances(category, n_train, seed, 0, design=design,
                                         spread=TRAINING_SPREAD.get(category, 1.0))
    _, canonical = canonical_model(category)
    cfg = ShapeSpaceConfig(latent_dim=LATENT_DIM[category], random_state=seed,
                           max_iterations=60 if quick else 200, training_points=800 if quick else 1500)
    space = ShapeSpace(cfg).fit(canonical, clouds, names=[o.name for o in objects],
                                metadata={"category": category}, progress=progress)
    return objects, space


def collect(category: str, n_train: int, seed: int, out: Path, quick: bool, camera, progress,
            design: str = "stratified") -> CategoryData:
    """Steps 1-3 for one category."""
    objects, space = build_shape_space(category, n_train, seed, quick, progress.enabled, design)
    config = inference_config(category, camera)
    demos, latents, clouds = [], [], []
    for i, obj in enumerate(objects):
        progress.set(f"{category}: teleoperating {obj.name}")
        got = demonstrate(obj, category, out / "recordings" / category, out / "calibration", seed=seed + i)
        if got:
            cloud = observe(obj, camera, random_state=seed * 1000 + i)
            x = infer_shape(space, cloud, config, table_z_m=0.0).x
            for d in got:
                demos.append(d)
                latents.append(x)
            clouds.append(cloud)
        progress.step()
    if len(demos) < 2:

        raise ExperimentError(f"{category}: only {len(demos)} of {len(objects)} training objects gave a stable grasp; "
                              "a grasp learner needs at least 2")
    return CategoryData(category, objects, space, demos, np.array(latents), clouds, config)


def fit_synergy_space(postures, n_components: int = 3) -> SynergySpace:
    """The synergy space of the demonstrated channel postures (n, 9)."""
    postures = np.asarray(postures, float)
    return SynergySpace(min(n_components, len(postures) - 1)).fit(postures)


def grasp_model(data: CategoryData, synergies: SynergySpace, seed: int, synergy_source: str) -> GraspModel:
    """Steps 4-5: per grasp type with at least 2 demonstrations its GPs and grasp frame (a type
    with fewer is left out, named in the metadata), and with several types the selector."""
    names = np.array([d.grasp_type or "grasp" for d in data.demos])
    press = {k.name: k.press for k in GRASP_TYPES.get(data.category, ())}
    order = [k.name for k in GRASP_TYPES.get(data.category, ())] + sorted(set(names.tolist()))
    types, meta_types, left_out = [], {}, {}
    for name in dict.fromkeys(order):
        rows = np.flatnonzero(names == name)
        if len(rows) < 2:
            if len(rows):
                left_out[name] = int(len(rows))
            continue
        demos = [data.demos[i] for i in rows]
        S = synergies.transform(np.stack([d.channel_q_rad for d in demos]))
        learner = GraspLearner(random_state=seed).fit(data.latents[rows], S)
        wrist_local = np.stack([d.wrist_pos_m - [0.0, 0.0, SCENE_TABLE_Z_M] for d in demos])
        frame = GraspFrame.from_demonstrations(data.space, data.latents[rows], wrist_local, palm_down_quat_wxyz())
        types.append(GraspType(name, learner, frame, press.get(name, True)))
        meta_types[name] = {"n_demonstrations": int(len(rows)), "loo_rmse": learner.loo_rmse().tolist(),
                            "kernels": learner.kernels()}
    if not types:
        raise ExperimentError(f"{data.category}: no grasp type has the 2 demonstrations a grasp learner needs")
    kept = np.isin(names, [t.name for t in types])
    selector = TypeSelector().fit(data.latents[kept], names[kept]) if len(types) > 1 else None
    meta = {"n_demonstrations": len(data.demos), "n_training_objects": len(data.objects),
            "synergy_source": synergy_source, "types": meta_types, "types_left_out": left_out,
            "loo_rmse": meta_types[types[0].name]["loo_rmse"], "kernels": meta_types[types[0].name]["kernels"]}
    return GraspModel(data.category, data.space, synergies, tuple(types), data.inference, meta, selector)
