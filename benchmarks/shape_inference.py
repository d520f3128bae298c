"""Shape inference from single noisy views of novel glasses: Chamfer distance and time per stage.

For each of ``--n`` novel generated glasses (``glass_test_set``, a stream disjoint from the
training set), the virtual depth camera renders one view at a random table position and yaw,
the tabletop segmentation cuts out the object, and

* ours: latent shape + pose inferred in the glass shape space (``infer_shape``, default settings);
* baseline: the canonical model placed by a similarity (rigid + scale) under the *same*
  constraints (yaw only, on the table at its known height, same EM and outliers:
  ``rigid_scale_baseline``);
* baseline: rigid CPD of the canonical model (no scale, full rotation, z free; the old baseline).

Each is compared to the true full model cloud (ray-cast, all sides) placed at the true pose by
the symmetric Chamfer distance. Fairness: the inference and baseline settings are the library
defaults, committed before the views of the default seed (2027, not the seed 7 the defaults
were once tuned on) were rendered; nothing here is tuned on them.

Usage: ``.venv/bin/python benchmarks/shape_inference.py [--n 20] [--space FILE] [--latent-dim 3] [--seed 2027]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402


def evaluate(n_test: int, seed: int, latent_dim: int = 3, n_train: int = 16, space=None, small: bool = False,
             echo=print) -> dict:
    """Stage timings [s] and per-view Chamfer distances [m] (ours, rigid+scale, rigid CPD)."""
    from learning.categories import canonical_model, glass_test_set, glass_training_set
    from learning.perception import observed_cloud
    from learning.shape_inference import (InferenceConfig, chamfer_distance, infer_shape, rigid_baseline,
                                          rigid_scale_baseline)
    from learning.shape_space import ShapeSpace, ShapeSpaceConfig
    from sim_backend.depth_camera import DepthCamera

    t = {}
    if space is None:
        t0 = time.perf_counter()
        _, C = canonical_model("glass")
        _, clouds = glass_training_set(n=n_train)
        t["generate + ray-cast training models"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        size = dict(canonical_points=200, training_points=400) if small else {}
        space = ShapeSpace(ShapeSpaceConfig(latent_dim=latent_dim, **size)).fit(C, clouds)
        t["build shape space (CPD + PCA-EM)"] = time.perf_counter() - t0
    objects, truths = glass_test_set(n_test, random_state=seed)
    camera, rng, config = DepthCamera(), np.random.default_rng(seed), InferenceConfig()
    table = camera.config.table_height_m
    rows, render_s, segment_s = [], [], []
    for i, (obj, truth_local) in enumerate(zip(objects, truths)):
        xy, yaw = rng.uniform(-0.08, 0.08, 2), rng.uniform(-np.pi, np.pi)
        t0 = time.perf_counter()
        frame = camera.render(obj, object_xy_m=xy, yaw_rad=yaw, random_state=int(rng.integers(1 << 31)))
        render_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        view = observed_cloud(frame)
        segment_s.append(time.perf_counter() - t0)
        truth = truth_local @ frame.object_pose[:3, :3].T + frame.object_pose[:3, 3]
        res = infer_shape(space, view, config, table_z_m=table)
        ours = chamfer_distance(res.model_m, truth)
        scaled = chamfer_distance(rigid_scale_baseline(space, view, config, table_z_m=table), truth)
        rigid = chamfer_distance(rigid_baseline(space, view, table_z_m=table), truth)
        rows.append((ours, scaled, rigid, res.time_s, res.iterations, len(view)))
        echo(f"glass {i:2d}: view {len(view):4d} pts | Chamfer ours {ours * 1e3:5.2f} mm, rigid+scale (same constraints) "
             f"{scaled * 1e3:5.2f} mm, rigid CPD {rigid * 1e3:5.2f} mm | {res.iterations:2d} it, "
             f"{res.time_s * 1e3:5.0f} ms", flush=True)
    a = np.array(rows)
    t["depth render (per view, median)"] = float(np.median(render_s))
    t["tabletop segmentation (per view, median)"] = float(np.median(segment_s))
    t["shape inference, registration only (per view, median)"] = float(np.median(a[:, 3]))
    return {"times": t, "chamfer": a[:, :3], "iterations": a[:, 4], "view_points": a[:, 5]}


def bench(quick: bool):
    """Rows for ``exograsp bench``: per-stage times against the paper's 10 s; Chamfer against the baselines."""
    from exograsp.bench import Row

    r = evaluate(1 if quick else 20, 2027, n_train=4 if quick else 16, small=quick, echo=lambda *a, **k: None)
    rows = [Row(f"glass: {stage}", s, "s", "paper's inference time", 10.0) for stage, s in r["times"].items()]
    ch = r["chamfer"].mean(axis=0) * 1e3
    rows += [Row("glass views: Chamfer, shape-space inference", ch[0], "mm", "rigid + scale, same constraints", ch[1]),
             Row("glass views: Chamfer, shape-space inference ", ch[0], "mm", "rigid CPD (old baseline)", ch[2])]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20, help="novel glasses (20)")
    parser.add_argument("--space", help="a saved glass shape space (default: build one from glass_training_set)")
    parser.add_argument("--latent-dim", type=int, default=3)
    parser.add_argument("--seed", type=int, default=2027, help="test views (2027; settings were fixed before them)")
    args = parser.parse_args()
    from learning.shape_space import ShapeSpace

    space = ShapeSpace.load(args.space) if args.space else None
    r = evaluate(args.n, args.seed, args.latent_dim, space=space)
    a = r["chamfer"]
    print(f"\nChamfer [mm] over {len(a)} views  (mean / max)")
    for name, col in (("shape-space inference", 0), ("rigid + scale, same constraints", 1), ("rigid CPD", 2)):
        print(f"  {name:32s} {a[:, col].mean() * 1000:6.2f} / {a[:, col].max() * 1000:6.2f}")
    print(f"  ours better than rigid + scale on {int(np.sum(a[:, 0] < a[:, 1]))}/{len(a)} views")
    for stage, s in r["times"].items():
        print(f"{stage}: {s:.3f} s")
    print(f"iterations mean {r['iterations'].mean():.1f}; view points mean {r['view_points'].mean():.0f}")


if __name__ == "__main__":
    main()
