"""The script that evaluated part of this run's test objects (kept as run; see report.md).

Usage: ``python docs/experiment/parts/eval_part.py CATEGORY OUT START STOP N_TEST ABLATION_N [VARIANTS]``
(VARIANTS: comma-separated variants for objects below ABLATION_N, default all four).

Evaluate test objects [start, stop) of an experiment run's category with the saved model, exactly as
run_experiment does (same test objects, poses, views, variants); appends to OUT/trials_part_START.jsonl."""
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
from exograsp.experiment import evaluate
from exograsp.experiment.run import CATEGORIES, _json, resolve_ik
from learning.categories import generate_instances
from learning.grasp_inference import GraspModel
from sim_backend.depth_camera import DepthCamera
from sim_backend.lift_test import LiftConfig

c, out, start, stop, n_test, abl = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
seed = 0
model = GraspModel.load(out / "models" / c)
ik, _ = resolve_ik("auto")
objs = generate_instances(c, n_test, seed, 1)[0]
rng = np.random.default_rng(np.random.SeedSequence([seed, 2, CATEGORIES.index(c)]))
camera = DepthCamera()
lift = LiftConfig(margin=True, hold_s=10.0)
for i, obj in enumerate(objs[:stop]):
    if i < start:
        rng.uniform(-0.05, 0.05, 2); rng.uniform(-np.pi, np.pi)  # the poses of the objects before
        continue
    ablated = tuple(sys.argv[7].split(",")) if len(sys.argv) > 7 else evaluate.VARIANTS
    variants = ablated if not abl or i < abl else ("learned",)
    trial = evaluate.evaluate_object(model, obj, camera, rng, ik=ik, lift=lift, variants=variants,
                                     image_dir=out / "failures", view_seed=10_000 + i)
    with open(out / f"trials_part_{start:02d}.jsonl", "a") as f:
        f.write(json.dumps({"category": c, **asdict(trial)}, default=_json) + "\n")
    print(i, trial.outcomes["learned"]["success"], flush=True)
