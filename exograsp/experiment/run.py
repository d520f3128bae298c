"""The whole experiment from scratch: per category training data and model, then the
evaluation on novel objects, then ``OUT/results.json`` and ``OUT/report.md``.

Sizes: 16 training spheres (the paper's 9; with two grasp types, 12 left a 5 mm gap at the
operator's switch from fingertips to palm, where the learned choice fell), 16 training glasses
(12 mugs); ``quick`` uses 3
training objects per category, shorter CPD runs, a 2 s hold and the ablations on the first test
object only, so a test runs it end to end.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from exograsp.experiment import evaluate, train
from exograsp.experiment.demos import demonstrate_taxonomy
from exograsp.experiment.errors import ExperimentError
from exograsp.experiment.evaluate import VARIANTS
from exograsp.experiment.report import write_report
from learning.categories import generate_instances
from learning.grasp_inference import GraspModel, SelfCollisionIK
from learning.synergies import SynergySpace
from sim_backend.depth_camera import DepthCamera
from sim_backend.errors import SimError
from sim_backend.lift_test import LiftConfig
from sim_backend.objects import MESH_SUFFIXES, load_mesh_object

CATEGORIES = ("sphere", "glass", "mug")
N_TRAIN = {"sphere": 16, "glass": 16, "mug": 12}
N_TRAIN_QUICK = 3
#: Object streams of ``generate_instances`` (0 is training) and pose streams of the evaluation.
TEST_STREAM, VALIDATION_STREAM = 1, 2
TEST_POSE_STREAM, VALIDATION_POSE_STREAM = 2, 3


@dataclass(frozen=True)
class ExperimentConfig:
    """categories; n_test novel objects per category; seed; test_meshes (a folder of the
    user's meshes, one category); quick; out folder; ik ("auto": the synergy IK when
    installed, "none"); synergies: what the synergy space is fitted on ("taxonomy": the
    operator's taxonomy session, the paper's 26 Feix grasps + 5 open configurations;
    "demos": this run's grasp demonstrations of all its categories; "category": each
    category's own demonstrations; "auto": category (on the validation stream the taxonomy
    space lifted 14/30 glasses, the demonstrations' 30/30; with the spheres' fingertip grasps
    one space of all categories lifted 19/30 spheres, their own 29/30); or the
    path of a saved ``SynergySpace`` .npz); n_train: training objects per category (0: the
    paper's sizes); ablation_n: run the ablation variants on the first this many test
    objects only (0: all; 1 when quick), the learned grasp on every one."""

    categories: tuple[str, ...] = ("sphere", "glass")
    n_test: int = 7
    seed: int = 0
    test_meshes: str = ""
    quick: bool = False
    out: str = "experiment"
    ik: str = "auto"
    synergies: str = "auto"
    n_train: int = 0
    ablation_n: int = 0
    jobs: int = 1
    validation: bool = False
    training_design: str = "stratified"


class Progress:
    """One tqdm bar over the experiment's units of work (training objects and test objects)."""

    def __init__(self, total: int, enabled: bool):

        self.enabled = enabled
        self.bar = tqdm(total=total, desc="experiment", unit="object", disable=not enabled)

    def set(self, text: str) -> None:
        self.bar.set_description(text[:60])

    def step(self) -> None:
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def resolve_ik(name: str):
    """The IK stage for ``GraspModel.infer`` and its name: ``learning.synergy_ik`` through
    ``SelfCollisionIK`` ("auto", "synergy_ik") or none ("none")."""
    if name == "none":
        return None, "none"
    if name not in ("auto", "synergy_ik"):
        raise ExperimentError(f"ik must be auto, synergy_ik or none, got {name!r}")

    return SelfCollisionIK(), "learning.synergy_ik (self-collision QP, corrects only colliding grasps)"


def test_objects(category: str, cfg: ExperimentConfig) -> list:
    """The novel objects: generated from the test stream, or the user's meshes."""
    if cfg.test_meshes:
        return load_test_meshes(cfg.test_meshes, category)

    return generate_instances(category, cfg.n_test, cfg.seed, VALIDATION_STREAM if cfg.validation else TEST_STREAM)[0]


def load_test_meshes(folder, category: str) -> list:
    """SimObjects from every .obj/.stl/.ply in ``folder`` (metres, z up, on z = 0)."""

    folder = Path(folder)
    if not folder.is_dir():
        raise ExperimentError(f"--test-meshes {folder}: not a folder; give a folder of .obj/.stl/.ply meshes")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise ExperimentError(f"--test-meshes {folder}: no .obj/.stl/.ply files in it")
    out = []
    for path in files:
        try:
            out.append(load_mesh_object(path, collision="hull" if category == "sphere" else "decompose"))
        except SimError as exc:
            raise ExperimentError(f"--test-meshes: {exc}") from exc
    return out


def run_experiment(cfg: ExperimentConfig, progress: bool = False) -> dict:
    """Run everything; returns the results (also written to ``OUT/results.json``)."""

    os.environ.setdefault("MUJOCO_GL", "egl")

    for c in cfg.categories:
        if c not in CATEGORIES:
            raise ExperimentError(f"unknown category {c!r}; valid categories: {', '.join(CATEGORIES)}")
    if cfg.test_meshes and len(cfg.categories) != 1:
        raise ExperimentError("--test-meshes evaluates one category: give exactly one --category")
    if cfg.n_test < 1:
        raise ExperimentError(f"--n-test must be >= 1, got {cfg.n_test}")
    if cfg.jobs < 1:
        raise ExperimentError(f"--jobs must be >= 1, got {cfg.jobs}")
    if cfg.validation and cfg.test_meshes:
        raise ExperimentError("--validation evaluates on generated validation objects: not with --test-meshes")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "trials.jsonl").unlink(missing_ok=True)
    _, ik_name = resolve_ik(cfg.ik)
    tests = {c: test_objects(c, cfg) for c in cfg.categories}
    n_train = {c: cfg.n_train or (N_TRAIN_QUICK if cfg.quick else N_TRAIN[c]) for c in cfg.categories}
    bar = Progress(sum(n_train.values()) + sum(len(t) for t in tests.values()), progress)
    camera = DepthCamera()
    t_start = time.perf_counter()
    try:
        data = {c: train.collect(c, n_train[c], cfg.seed, out, cfg.quick, camera, bar, cfg.training_design) for c in cfg.categories}
        synergies, source = _synergy_space(cfg, data, out)
        models = {c: train.grasp_model(data[c], synergies[c], cfg.seed, source[c]) for c in cfg.categories}
        for c, m in models.items():
            m.save(out / "models" / c)
        lift = LiftConfig(margin=True, hold_s=2.0 if cfg.quick else 10.0)
        trials = {c: evaluate_category(c, tests[c], cfg, lift, out, bar) for c in cfg.categories}
    finally:
        bar.close()
    results = summarise(cfg, data, models, synergies, trials, ik_name, source, time.perf_counter() - t_start)
    results["hold_s"] = lift.hold_s
    (out / "results.json").write_text(json.dumps(results, indent=1, default=_json))

    write_report(out, results, data, models, synergies[cfg.categories[0]])
    return results


def evaluate_category(category: str, objects: list, cfg: ExperimentConfig, lift: LiftConfig, out: Path,
                      bar: Progress) -> list:
    """Lift-test ``objects`` with the saved model ``out/models/<category>``, ``cfg.jobs``
    objects at a time (each in a worker process); the poses are drawn in order first, so the
    trials do not depend on the number of jobs. Appends each trial to ``out/trials.jsonl``."""

    stream = VALIDATION_POSE_STREAM if cfg.validation else TEST_POSE_STREAM
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, stream, CATEGORIES.index(category)]))
    poses = evaluate.draw_poses(rng, len(objects))
    ablation_n = cfg.ablation_n or (1 if cfg.quick else 0)
    jobs = [(str(out / "models" / category), obj, poses[i], cfg.ik,
             evaluate.VARIANTS if not ablation_n or i < ablation_n else ("learned",), lift,
             str(out / "failures"), 10_000 + i) for i, obj in enumerate(objects)]
    trials: list = [None] * len(jobs)

    def done(i: int, trial) -> None:
        trials[i] = trial
        with open(out / "trials.jsonl", "a") as f:  # progress on disk, one line per object
            f.write(json.dumps({"category": category, **asdict(trial)}, default=_json) + "\n")
        bar.set(f"{category}: lifted {trial.name}")
        bar.step()

    if cfg.jobs <= 1:
        for i, job in enumerate(jobs):
            done(i, _evaluate_job(*job))
        return trials
    with ProcessPoolExecutor(max_workers=cfg.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_evaluate_job, *job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
    return trials


_MODELS: dict = {}  # per process: model folder -> GraspModel
_STAGES: dict = {}  # per process: ik name -> (IK stage, DepthCamera)


def _evaluate_job(model_dir: str, obj, pose: dict, ik_name: str, variants, lift, image_dir: str, view_seed: int):
    """One test object's trial (in a worker process or in this one); the model, the IK stage
    and the camera are made once per process."""

    os.environ.setdefault("MUJOCO_GL", "egl")
    if model_dir not in _MODELS:
        _MODELS[model_dir] = GraspModel.load(model_dir)
    if ik_name not in _STAGES:
        _STAGES[ik_name] = (resolve_ik(ik_name)[0], DepthCamera())
    ik, camera = _STAGES[ik_name]
    return evaluate.evaluate_object(_MODELS[model_dir], obj, camera, pose, ik=ik, lift=lift,
                                    variants=variants, image_dir=Path(image_dir), view_seed=view_seed)


def _synergy_space(cfg: ExperimentConfig, data: dict, out: Path) -> tuple[dict, dict]:
    """({category: SynergySpace}, {category: a sentence saying what it was fitted on})."""

    which = cfg.synergies if cfg.synergies != "auto" else "category"
    if which == "category":  # each category's own demonstrations
        spaces = {c: train.fit_synergy_space(np.stack([d.channel_q_rad for d in cd.demos])) for c, cd in data.items()}
        return spaces, {c: f"the {len(cd.demos)} grasp demonstrations of {c} in this run" for c, cd in data.items()}
    if which.endswith(".npz"):
        space = SynergySpace.load(which)
        source = f"the synergy space in {which} ({space.n_samples_} postures)"
    elif which == "taxonomy":
        demos = demonstrate_taxonomy(out / "recordings", out / "calibration", cfg.seed)
        postures = np.stack([d.channel_q_rad for d in demos])
        space, source = train.fit_synergy_space(postures), (
            f"the {len(postures)} postures of the operator's taxonomy session "
            "(26 Feix grasps + 5 open configurations, teleoperated in lockstep)")
    elif which == "demos":
        postures = np.stack([d.channel_q_rad for cd in data.values() for d in cd.demos])
        space, source = train.fit_synergy_space(postures), (f"the {len(postures)} grasp demonstrations of this run "
                                                            f"({', '.join(cfg.categories)})")
    else:
        raise ExperimentError(f"synergies must be category, demos, taxonomy, auto or a .npz file, got {cfg.synergies!r}")
    return {c: space for c in data}, {c: source for c in data}


def summarise(cfg, data, models, synergies, trials, ik_name, synergy_source, wall_s) -> dict:
    """The results: per category success counts per variant, failures, margins, timings."""

    cats = {}
    times: dict[str, list] = {}
    for c, ts in trials.items():
        entry = {"n": len(ts), "n_train_objects": len(data[c].objects), "n_demonstrations": len(data[c].demos)}
        for v in VARIANTS:
            outs = [t.outcomes[v] for t in ts if v in t.outcomes]
            margins = [o["margin_n"] for o in outs if o["success"] and np.isfinite(o["margin_n"])]
            fails = {}
            for o in outs:
                if not o["success"]:
                    fails[o["failure"]] = fails.get(o["failure"], 0) + 1
            entry[v] = {"success": sum(o["success"] for o in outs), "n": len(outs), "failures": fails,
                        "margin_n_median": float(np.median(margins)) if margins else None}
        entry["success"] = entry["learned"]["success"]
        entry["grasp_types"] = {t.name: {"n_demonstrations": models[c].metadata["types"][t.name]["n_demonstrations"],
                                         "chosen": sum(tr.grasp_type == t.name for tr in ts),
                                         "success": sum(tr.grasp_type == t.name and tr.outcomes["learned"]["success"]
                                                        for tr in ts)}
                                for t in models[c].types}
        entry["loo_rmse"] = models[c].metadata["loo_rmse"]
        entry["explained_variance_ratio"] = data[c].space.pca_.explained_variance_ratio_.tolist()
        entry["trials"] = [asdict(t) for t in ts]
        cats[c] = entry
        for t in ts:
            for k, v in t.timings_s.items():
                times.setdefault(k, []).append(v)
    inference = {k: {"median": float(np.median(v)), "mean": float(np.mean(v)), "max": float(np.max(v))}
                 for k, v in times.items()}
    first = next(iter(synergies))
    return {"config": asdict(cfg), "categories": cats, "inference_s": inference, "ik": ik_name,
            "synergies": _synergy_entry(synergies[first], synergy_source[first]),
            **({"synergies_per_category": {c: _synergy_entry(synergies[c], synergy_source[c]) for c in cats}}
               if len({id(s) for s in synergies.values()}) > 1 else {}),
            "wall_s": wall_s}


def _synergy_entry(space: SynergySpace, source: str) -> dict:
    return {"source": source, "n_components": int(space.n_components),
            "explained_variance_ratio": space.all_explained_variance_ratio_.tolist()}


def _json(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
