"""Evaluating a category's grasp model on novel objects (the paper's simulated test).

Each test object stands at a random table pose (xy uniform in ±``xy_range_m``, yaw uniform),
is seen once by the virtual depth camera (noise, dropout) and segmented; the model infers
the grasp from that view alone (``GraspModel.infer``); the MuJoCo lift test
(``sim_backend.lift_test``) executes it. Variants, on the same view and pose (the hand closes along ruckig's plan, ``learning.execution``):

- ``learned``: the GPs' synergies, IK-corrected when an IK is given (``ik_failed`` when the
  IK finds no collision-free grasp);
- ``learned_no_ik``: the GPs' synergies as they are (the same trial as ``learned`` when no
  IK is given or it changed nothing);
- ``mean``: the category's mean training grasp; ``nearest``: the grasp of the training
  object nearest in latent space. Both use the learned pre-grasp pose.

With several grasp types (``learning.grasp_types``) every variant uses the type the model
chose for the view (its pre-grasp pose and execution; ``mean`` and ``nearest`` among that
type's training grasps); a type that does not press closes at the pre-grasp pose (the
lift test's move-in at most the grasp frame's standoff).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from exograsp.experiment.train import SCENE_TABLE_Z_M, observe
from learning.errors import LearningError
from learning.execution import plan_motion
from sim_backend.errors import SimError
from sim_backend.lift_test import LiftConfig, lift_trial

VARIANTS = ("learned", "learned_no_ik", "mean", "nearest")


@dataclass
class Trial:
    """One test object's outcome per variant (``outcomes[variant]`` = dict of the lift result)."""

    name: str
    params: dict
    pose: dict
    latent: list
    timings_s: dict
    ik: dict
    outcomes: dict = field(default_factory=dict)
    image: str = ""
    grasp_type: str = ""


def draw_poses(rng, n: int, xy_range_m: float = 0.05) -> list[dict]:
    """``n`` random table poses, in order: xy uniform in ±``xy_range_m``, yaw uniform in [-π, π)."""

    poses = []
    for _ in range(n):
        xy = rng.uniform(-xy_range_m, xy_range_m, 2)
        poses.append({"xy_m": xy.tolist(), "yaw_rad": float(rng.uniform(-np.pi, np.pi))})
    return poses


def evaluate_object(model, obj, camera, pose: dict, ik=None, variants=VARIANTS, lift: LiftConfig | None = None,
                    image_dir: Path | None = None, view_seed: int = 0) -> Trial:
    """Infer and lift-test one novel object at ``pose`` (from ``draw_poses``; see the module docstring)."""

    xy, yaw = np.asarray(pose["xy_m"], float), float(pose["yaw_rad"])
    lift = lift or LiftConfig(margin=True)
    try:
        cloud = observe(obj, camera, xy, yaw, random_state=view_seed)
        plan = model.infer(cloud, table_z_m=0.0, ik=ik)
    except (LearningError, SimError) as exc:  # perception or registration failed on this view
        return Trial(obj.name, _params(obj), pose, [], {}, {"error": str(exc)},
                     {v: _outcome_dict(None, "perception") for v in variants})
    shift = np.array([0.0, 0.0, SCENE_TABLE_Z_M])
    wrist = plan.wrist_pos_m + shift
    obj_pos = np.array([xy[0], xy[1], SCENE_TABLE_Z_M])
    targets = {"learned": plan.q_rad}
    if "learned_no_ik" in variants:
        targets["learned_no_ik"] = model.channel_targets(plan.s)
    if "mean" in variants:
        targets["mean"] = model.channel_targets(model.mean_synergies(plan.grasp_type))
    if "nearest" in variants:
        targets["nearest"] = model.channel_targets(model.nearest_synergies(plan.x, plan.grasp_type))
    if not plan.press:
        lift = replace(lift, max_move_in_m=model.grasp_type(plan.grasp_type).frame.standoff_m)
    trial = Trial(obj.name, _params(obj), pose, plan.x.tolist(), plan.timings_s, plan.ik_info,
                  grasp_type=plan.grasp_type)
    done: list[tuple[np.ndarray, dict]] = []
    for variant in variants:
        q = targets[variant]
        same = next((res for q0, res in done if np.allclose(q0, q, atol=1e-9)), None)
        if same is not None:  # the same grasp: the same deterministic trial
            trial.outcomes[variant] = dict(same)
            continue
        if variant == "learned" and plan.ik_info.get("failed"):  # no collision-free grasp near the GPs' one
            trial.outcomes[variant] = _outcome_dict(None, "ik_failed")
            continue
        render = "failure" if variant == "learned" and image_dir is not None else "never"
        r = lift_trial(obj, obj_pos, yaw, wrist, plan.wrist_quat_wxyz, q, lift, render=render,
                       plan_close=ruckig_closing)
        res = _outcome_dict(r)
        res["q_rad"] = np.round(q, 4).tolist()
        if r.image is not None:
            image_dir.mkdir(parents=True, exist_ok=True)
            trial.image = str(_save_png(r.image, image_dir / f"{obj.name}.png"))
        trial.outcomes[variant] = res
        done.append((q, res))
    return trial


def ruckig_closing(q_from, q_to, period_s: float) -> list:
    """The closing motion as the hand node executes a learned grasp: ruckig's jerk-limited
    plan (``learning.execution.plan_motion``) sampled every physics-command period."""

    return list(plan_motion(q_from, q_to, period_s=period_s).q_rad)


def _outcome_dict(r, failure: str = "") -> dict:
    if r is None:
        return {"success": False, "failure": failure, "lift_m": 0.0, "margin_n": float("nan"), "move_in_m": 0.0}
    return {"success": bool(r.success), "failure": r.failure, "lift_m": round(float(r.lift_m), 4),
            "margin_n": float(r.margin_n), "move_in_m": round(float(r.move_in_m), 4),
            "n_warnings": int(r.n_warnings)}


def _params(obj) -> dict:
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in obj.params.items() if k != "activations"}


def _save_png(image: np.ndarray, path: Path) -> Path:

    matplotlib.use("Agg")

    plt.imsave(path, image)
    return path
