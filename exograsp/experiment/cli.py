"""``exograsp experiment`` (the paper's grasp experiment end to end) and ``exograsp infer``
(a grasp for one observed cloud from a trained category model)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    """Add ``experiment`` and ``infer`` to the root parser's ``subparsers``."""
    p = subparsers.add_parser(
        "experiment", help="learn grasps from shape and lift-test them on novel objects in MuJoCo",
        description="From scratch: teleoperated demonstrations of each category's training objects (lockstep, "
                    "force feedback, recorded and exported), the synergy space, the shape spaces, training pairs "
                    "(shape descriptor of each object's single noisy view -> synergies), one GP per synergy; then "
                    "novel objects at random table poses, each seen once, grasped and lifted 10 cm (success: held "
                    "10 s), with the mean-grasp, nearest-grasp and no-IK ablations. Writes OUT/report.md, "
                    "OUT/results.json and OUT/models/<category> (for 'exograsp infer').")
    p.add_argument("--category", action="append", choices=("sphere", "glass", "mug"),
                   help="category to run (repeatable; default: sphere and glass)")
    p.add_argument("--n-test", type=int, default=7, help="novel test objects per category (default: 7, the paper's)")
    p.add_argument("--seed", type=int, default=0, help="seed of objects, poses, views and the operator (default: 0)")
    p.add_argument("--test-meshes", type=Path, default=None,
                   help="evaluate on the meshes in this folder (.obj/.stl/.ply, metres, z up, standing on z = 0) "
                        "instead of generated objects; needs exactly one --category")
    p.add_argument("--quick", action="store_true",
                   help="3 training objects per category, short CPD, a 2 s hold, the ablations on the first test "
                        "object only (a minute or two; for tests)")
    p.add_argument("--ik", choices=("auto", "none", "synergy_ik"), default="auto",
                   help="self-collision correction of the inferred synergies (default: auto = learning.synergy_ik "
                        "when installed)")
    p.add_argument("--synergies", default="auto", metavar="auto|category|demos|taxonomy|FILE.npz",
                   help="fit the synergy space on each category's own grasp demonstrations (category), on this "
                        "run's demonstrations of all categories (demos), on the operator's taxonomy session (the "
                        "paper's 31 postures), or load a saved one (default: auto = category, which lifted the "
                        "most validation objects)")
    p.add_argument("--n-train", type=int, default=0,
                   help="training objects per category (default: 16 spheres, the paper's 16 glasses; 12 mugs)")
    p.add_argument("--ablation-n", type=int, default=0,
                   help="run the mean/nearest/no-IK ablations on the first N test objects only (default: all; 1 with "
                        "--quick)")
    p.add_argument("--jobs", "-j", type=int, default=1,
                   help="test objects lift-tested at a time, each in its own process (default: 1; the results "
                        "do not depend on it)")
    p.add_argument("--validation", action="store_true",
                   help="evaluate on the validation objects and poses (a stream neither training nor test) "
                        "instead of the test objects: for tuning settings without looking at the test set")
    p.add_argument("--training-design", choices=("stratified", "random"), default="stratified",
                   help="how training objects are drawn: a Latin hypercube over the category's size/shape "
                        "quantiles, so few objects span the category, or independent random draws like the test "
                        "objects (default: stratified)")
    p.add_argument("--out", type=Path, default=Path("experiment"), help="output folder (default: experiment/)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line (last line of output)")
    p.add_argument("--merge", action="append", type=Path, metavar="RUN_DIR",
                   help="instead of running: merge finished runs (e.g. one per category, run in parallel) into "
                        "one report in --out (repeatable)")
    p.set_defaults(func=_cmd_experiment)

    q = subparsers.add_parser(
        "infer", help="infer a grasp for one observed point cloud with a trained category model",
        description="Registers the cloud (object on a table at z = table height, z up, metres; .pcd/.ply/.xyz/.pts "
                    "or .npy) in the category's shape space, predicts the synergies with the GPs, corrects them "
                    "with the synergy IK when available, and prints the channel targets, the pre-grasp wrist pose "
                    "and the time of each stage.")
    q.add_argument("cloud", type=Path, help="observed object cloud (N, 3) [m]")
    q.add_argument("--model", type=Path, required=True, help="MODEL_DIR written by 'exograsp experiment' "
                                                            "(OUT/models/<category>)")
    q.add_argument("--table-z", type=float, default=0.0, help="height of the table plane [m] (default: 0)")
    q.add_argument("--json", action="store_true", help="print the result as one JSON line")
    q.set_defaults(func=_cmd_infer)


def _cmd_experiment(args) -> int:
    from exograsp.experiment.errors import ExperimentError
    from exograsp.experiment.run import ExperimentConfig, run_experiment
    from learning.errors import LearningError
    from sim_backend.errors import SimError

    cfg = ExperimentConfig(categories=tuple(args.category or ("sphere", "glass")), n_test=args.n_test,
                           seed=args.seed, test_meshes=str(args.test_meshes or ""), quick=args.quick,
                           out=str(args.out), ik=args.ik, synergies=args.synergies,
                           n_train=args.n_train, ablation_n=args.ablation_n, jobs=args.jobs,
                           validation=args.validation, training_design=args.training_design)
    try:
        if args.merge:
            from exograsp.experiment.report import merge_runs

            missing = [str(d) for d in args.merge if not (d / "results.json").is_file()]
            if missing:
                raise ExperimentError(f"--merge: no results.json in {', '.join(missing)}; give finished run folders")
            results = merge_runs(args.merge, args.out)
        else:
            results = run_experiment(cfg, progress=sys.stderr.isatty())
    except (ExperimentError, LearningError, SimError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = {"categories": {c: {k: e[k] for k in ("success", "n", "learned", "learned_no_ik", "mean", "nearest")}
                              for c, e in results["categories"].items()},
               "inference_s": results["inference_s"], "ik": results["ik"], "report": str(Path(cfg.out) / "report.md")}
    if args.json:
        print(json.dumps(summary))
    else:
        for c, e in results["categories"].items():
            print(f"{c}: learned {e['success']}/{e['n']}, mean grasp {e['mean']['success']}/{e['mean']['n']}, "
                  f"nearest {e['nearest']['success']}/{e['nearest']['n']}, failures {e['learned']['failures'] or 'none'}")
        tot = results["inference_s"].get("total")
        if tot:
            print(f"inference per object: median {tot['median']:.3f} s, max {tot['max']:.3f} s")
        print(f"report: {summary['report']}")
    return 0


def _cmd_infer(args) -> int:
    import numpy as np

    from learning.categories import load_model_file
    from learning.errors import LearningError
    from learning.grasp_inference import GraspModel

    from exograsp.experiment.run import resolve_ik

    try:
        model = GraspModel.load(args.model)
        cloud = np.load(args.cloud) if args.cloud.suffix == ".npy" else load_model_file(args.cloud)
        ik, ik_name = resolve_ik("auto")
        plan = model.infer(cloud, table_z_m=args.table_z, ik=ik)
    except (LearningError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = {"category": model.category, **plan.summary(), "ik_stage": ik_name}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{model.category}: latent {np.round(plan.x, 4).tolist()}, synergies {np.round(plan.s_final, 3).tolist()}")
    print("channel targets [rad]: " + ", ".join(f"{n} {v:.3f}" for n, v in zip(out["channel_names"], plan.q_rad)))
    print(f"pre-grasp wrist: position {np.round(plan.wrist_pos_m, 4).tolist()} m, quaternion "
          f"{np.round(plan.wrist_quat_wxyz, 4).tolist()}")
    print("stages [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in plan.timings_s.items()))
    return 0
