"""Shape inference on a category of sparse, non-uniform, noisy scans, against the hindsight-best instance.

The category (``learning.sparse_scans.scan_category``): 10 training and 3 test glasses, each a
scan of 250-450 points (one-sided density, two holes, 1.5 mm noise) ray-cast from its mesh.
The shape space is built from the training scans only: the medoid scan as start, its dense
mean shape as the canonical model (``canonical="mean"``). Each test scan is cut into its four
horizontal half views; for each, ours (``infer_shape`` from the half view, table at z = 0) and
the training scan that is closest to the full test scan *with hindsight* (the best a lookup
could ever do) are compared to the full test scan by the symmetric Chamfer distance.

Usage: ``.venv/bin/python benchmarks/sparse_scans.py [--train 10] [--test 3] [--seed 0]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

#: the inference settings of this benchmark (fixed; see docs/shape_space.md for how they were chosen)
INFERENCE = dict(model_points=400, max_iterations=40, sigma2_start="nearest", start="arc")


def evaluate(n_train: int, n_test: int, seed: int, echo=print) -> dict:
    from threadpoolctl import threadpool_limits

    from learning.canonical import medoid_index
    from learning.shape_inference import InferenceConfig, chamfer_distance, infer_shape
    from learning.shape_space import ShapeSpace, ShapeSpaceConfig
    from learning.sparse_scans import half_views, hindsight_best, scan_category

    t0 = time.perf_counter()
    train, test = scan_category(n_train, n_test, seed)
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        start = medoid_index(train)
        space = ShapeSpace(ShapeSpaceConfig(canonical="mean")).fit(train[start], train)
    t_build = time.perf_counter() - t0
    echo(f"{n_train} training scans ({min(map(len, train))}-{max(map(len, train))} points), built in {t_build:.1f} s; "
         f"CPD fit RMS {np.round(space.fit_rms_m_ * 1e3, 1).tolist()} mm", flush=True)
    ours, hind, times = [], [], []
    config = InferenceConfig(**INFERENCE)
    for i, full in enumerate(test):
        j, h = hindsight_best(train, full)
        for name, view in half_views(full):
            res = infer_shape(space, view, config, table_z_m=0.0)
            ours.append(chamfer_distance(res.model_m, full))
            hind.append(h)
            times.append(res.time_s)
            echo(f"test {i} {name} ({len(view):3d} pts): ours {ours[-1] * 1e3:5.2f} mm, hindsight-best "
                 f"(training {j}) {h * 1e3:5.2f} mm, {res.time_s * 1e3:4.0f} ms", flush=True)
    return {"ours": np.array(ours), "hindsight": np.array(hind), "times": np.array(times), "generate_s": t_gen,
            "build_s": t_build}


def bench(quick: bool):
    """Rows for ``exograsp bench``: mean Chamfer against the hindsight-best training scan; time per view."""
    from exograsp.bench import Row

    r = evaluate(4 if quick else 10, 1 if quick else 3, 0, echo=lambda *a, **k: None)
    return [Row("sparse scans: half-view reconstruction, Chamfer (mean)", float(r["ours"].mean()) * 1e3, "mm",
                "hindsight-best training scan", float(r["hindsight"].mean()) * 1e3),
            Row("sparse scans: inference per half view (median)", float(np.median(r["times"])), "s",
                "paper's inference time", 10.0),
            Row("sparse scans: build shape space", r["build_s"], "s")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=10)
    parser.add_argument("--test", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    r = evaluate(args.train, args.test, args.seed)
    print(f"\nover {len(r['ours'])} half views: ours {r['ours'].mean() * 1e3:.2f} mm, hindsight-best "
          f"{r['hindsight'].mean() * 1e3:.2f} mm (ours better on {int(np.sum(r['ours'] < r['hindsight']))}); "
          f"inference median {np.median(r['times']):.3f} s, max {r['times'].max():.3f} s")


if __name__ == "__main__":
    main()
