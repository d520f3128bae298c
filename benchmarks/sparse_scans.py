"""Shape inference on a category of sparse, non-uniform, noisy scans, against the hindsight-best instance.

The category (``learning.sparse_scans.scan_category``): 10 training and 3 test glasses per seed, each a
scan of 250-450 points (one-sided density, two holes, 1.5 mm noise) ray-cast from its mesh. The shape
space is built from the training scans only: the medoid scan as start, its dense mean shape as the
canonical model (``canonical="mean"``), CPD and latent settings ``SPACE``. Each test scan is cut into its
four horizontal half views; for each, ours (``infer_shape`` from the half view, table at z = 0) and the
training scan that is closest to the full test scan *with hindsight* (the best a lookup could ever do)
are compared to the full test scan by the symmetric Chamfer distance.

Protocol (fixed before any evaluation seed was looked at): ``SPACE`` and ``INFERENCE`` were chosen by
cross-validation on the *training* scans of the development seeds 1 and 3 only
(``learning.shape_cv.cross_validate``: 2 folds, β ∈ {1, 2, 4}, λ = 2, K ∈ {2, 3, 4}; ``--cv`` reruns
it on the chosen seeds' training scans); the evaluation seeds are 0 (the benchmark's default) and 5-7.

Usage: ``.venv/bin/python benchmarks/sparse_scans.py [--seeds 0,5,6,7] [--train 10] [--test 3] [--cv]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

#: the shape space of this benchmark (fixed by training-set cross-validation, see the docstring)
SPACE = dict(canonical="mean", beta=2.0, lam=2.0, latent_dim=4)
#: the inference settings of this benchmark (fixed; see docs/shape_space.md)
INFERENCE = dict(model_points=400, max_iterations=40, sigma2_start="nearest", start="arc")


def evaluate(n_train: int, n_test: int, seed: int, echo=print, space_config: dict | None = None) -> dict:
    from threadpoolctl import threadpool_limits

    from learning.canonical import medoid_index
    from learning.shape_inference import InferenceConfig, chamfer_distance, infer_shape
    from learning.shape_space import ShapeSpace, ShapeSpaceConfig
    from learning.sparse_scans import half_views, hindsight_best, scan_category

    t0 = time.perf_counter()
    train, test = scan_category(n_train, n_test, seed)
    t_gen = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    with threadpool_limits(limits=1, user_api="blas"):
        start = medoid_index(train)
        space = ShapeSpace(ShapeSpaceConfig(**(space_config or SPACE))).fit(train[start], train)
    t_build, c_build = time.perf_counter() - t0, time.process_time() - c0
    echo(f"seed {seed}: {n_train} training scans ({min(map(len, train))}-{max(map(len, train))} points), built in "
         f"{t_build:.1f} s ({c_build:.1f} s CPU); CPD fit RMS {np.round(space.fit_rms_m_ * 1e3, 1).tolist()} mm",
         flush=True)
    ours, hind, times, cpu = [], [], [], []
    config = InferenceConfig(**INFERENCE)
    for i, full in enumerate(test):
        j, h = hindsight_best(train, full)
        for name, view in half_views(full):
            c0 = time.process_time()
            res = infer_shape(space, view, config, table_z_m=0.0)
            cpu.append(time.process_time() - c0)
            ours.append(chamfer_distance(res.model_m, full))
            hind.append(h)
            times.append(res.time_s)
            echo(f"  test {i} {name} ({len(view):3d} pts): ours {ours[-1] * 1e3:5.2f} mm, hindsight-best "
                 f"(training {j}) {h * 1e3:5.2f} mm, {res.time_s * 1e3:4.0f} ms ({cpu[-1] * 1e3:.0f} ms CPU)", flush=True)
    return {"ours": np.array(ours), "hindsight": np.array(hind), "times": np.array(times), "cpu": np.array(cpu),
            "generate_s": t_gen, "build_s": t_build, "build_cpu_s": c_build}


def bench(quick: bool):
    """Rows for ``exograsp bench``: mean Chamfer against the hindsight-best training scan; time per view."""
    from exograsp.bench import Row

    r = evaluate(5 if quick else 10, 1 if quick else 3, 0, echo=lambda *a, **k: None)  # 5 clouds span 4 latents
    return [Row("sparse scans: half-view reconstruction, Chamfer (mean)", float(r["ours"].mean()) * 1e3, "mm",
                "hindsight-best training scan", float(r["hindsight"].mean()) * 1e3),
            Row("sparse scans: inference per half view (median)", float(np.median(r["times"])), "s",
                "paper's inference time", 10.0),
            Row("sparse scans: inference per half view (median, CPU time)", float(np.median(r["cpu"])), "s",
                "issue 15's bound", 0.25),
            Row("sparse scans: build shape space", r["build_s"], "s")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="comma-separated category seeds (0; evaluation seeds: 0,5,6,7)")
    parser.add_argument("--train", type=int, default=10, help="training scans (10; at least 5 for 4 latents)")
    parser.add_argument("--test", type=int, default=3)
    parser.add_argument("--cv", action="store_true", help="only cross-validate SPACE on each seed's training scans")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    if args.cv:
        from learning.shape_cv import cross_validate
        from learning.shape_inference import InferenceConfig
        from learning.sparse_scans import scan_category

        for seed in seeds:
            r = cross_validate(scan_category(args.train, args.test, seed)[0], inference=InferenceConfig(**INFERENCE))
            print(f"seed {seed}: best (beta, lam, K) = {r.best}; " + ", ".join(
                f"{k}: {v * 1e3:.2f} mm" for k, v in sorted(r.scores.items())), flush=True)
        return
    rs = [evaluate(args.train, args.test, seed) for seed in seeds]
    for seed, r in zip(seeds, rs):
        print(f"seed {seed}: ours {r['ours'].mean() * 1e3:.2f} mm, hindsight-best {r['hindsight'].mean() * 1e3:.2f} mm "
              f"over {len(r['ours'])} half views (ours better on {int(np.sum(r['ours'] < r['hindsight']))})")
    ours, hind = np.concatenate([r["ours"] for r in rs]), np.concatenate([r["hindsight"] for r in rs])
    times, cpu = np.concatenate([r["times"] for r in rs]), np.concatenate([r["cpu"] for r in rs])
    print(f"\nover {len(ours)} half views: ours {ours.mean() * 1e3:.2f} mm, hindsight-best {hind.mean() * 1e3:.2f} mm "
          f"(ours better on {int(np.sum(ours < hind))}); inference per view median {np.median(times):.3f} s wall, "
          f"{np.median(cpu):.3f} s CPU (max {times.max():.3f} s wall); build median "
          f"{np.median([r['build_s'] for r in rs]):.1f} s wall, {np.median([r['build_cpu_s'] for r in rs]):.1f} s CPU")


if __name__ == "__main__":
    main()
