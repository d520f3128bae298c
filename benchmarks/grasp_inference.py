"""Grasp inference per object, stage by stage: registration, GPs, IK (and the total).

For each category, ``--n`` novel objects (the test stream) are each seen once by the virtual
depth camera at a random table pose and segmented; ``GraspModel.infer`` then runs on the view
(the view's rendering and segmentation are not timed: they stand for the sensor). Prints the
median / mean / max seconds of each stage; the target is a median total <= 0.5 s per object
(the paper: 10 +- 0.8 s). ``total_cpu`` is the process's CPU time for the whole
inference (BLAS single-threaded): on a machine shared with other work it stays what the
inference costs while the wall-clock stages grow with the load. Models come from ``--models DIR`` (an experiment's ``OUT/models``);
without it, ``exograsp experiment --quick`` builds them in a temporary folder first.

Usage: ``.venv/bin/python benchmarks/grasp_inference.py [--n 20] [--models OUT/models]
[--category sphere --category glass --category mug]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="novel objects per category (20)")
    parser.add_argument("--models", type=Path, help="folder of category models (OUT/models of an experiment)")
    parser.add_argument("--category", action="append", help="categories (default: sphere, glass, mug)")
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    cats = args.category or ["sphere", "glass", "mug"]

    from exograsp.experiment.run import resolve_ik
    from exograsp.experiment.train import observe
    from learning.categories import generate_instances
    from learning.grasp_inference import GraspModel
    from sim_backend.depth_camera import DepthCamera

    models_dir = args.models
    if models_dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="grasp_bench_"))
        cmd = [sys.executable, "-m", "exograsp", "experiment", "--quick", "--n-test", "1", "--out", str(tmp)]
        for c in cats:
            cmd += ["--category", c]
        print("building models:", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        models_dir = tmp / "models"
    ik, ik_name = resolve_ik("auto")
    camera = DepthCamera()
    rng = np.random.default_rng(args.seed)
    all_times: dict[str, list[float]] = {}
    for c in cats:
        model = GraspModel.load(models_dir / c)
        objects = generate_instances(c, args.n, args.seed, 1)[0]
        warm = observe(objects[0], camera, (0.0, 0.0), 0.0, random_state=99)
        model.infer(warm, table_z_m=0.0, ik=ik)  # loads the collision model once (not timed)
        times: dict[str, list[float]] = {}
        for i, obj in enumerate(objects):
            cloud = observe(obj, camera, rng.uniform(-0.05, 0.05, 2), rng.uniform(-np.pi, np.pi), random_state=i)
            cpu0 = time.process_time()
            plan = model.infer(cloud, table_z_m=0.0, ik=ik)
            plan.timings_s["total_cpu"] = time.process_time() - cpu0  # CPU seconds: what load cannot inflate
            for k, v in plan.timings_s.items():
                times.setdefault(k, []).append(v)
                all_times.setdefault(k, []).append(v)
        _print(f"{c} ({args.n} objects, IK: {ik_name})", times)
    _print("all", all_times)


def _print(title: str, times: dict) -> None:
    print(title)
    for k, v in times.items():
        v = np.asarray(v)
        print(f"  {k:13s} median {np.median(v):.4f} s  mean {v.mean():.4f} s  max {v.max():.4f} s")


if __name__ == "__main__":
    main()
