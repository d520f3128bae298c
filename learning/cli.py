"""``exograsp shapespace ...``: build, inspect and use category shape spaces.

* ``build (--category sphere|glass | --from DIR) --out FILE [--latent-dim K]``: CPD of the
  canonical model onto every training model, PCA-EM, one ``.npz`` file;
* ``infer FILE CLOUD --out RECON.ply``: latent shape and pose of a partial view, the
  reconstructed full model written as a point cloud;
* ``show FILE [--save PNG]``: what the space holds; the PNG shows the shapes along each
  latent component (columns -s, 0, +s standard deviations; side view x-z, shade = depth y).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np


def _run(handler):
    """Wrap a handler: our errors become one clear line on stderr and exit code 1."""

    def func(args):
        from learning.errors import LearningError
        from sim_backend.errors import SimError

        try:
            return handler(args)
        except (LearningError, SimError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1

    return func


MAX_POINTS = 200_000  # learning.point_clouds.MAX_POINTS (not imported: --help stays fast)


def _positive_int(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser("shapespace", help="category shape spaces: build, infer a shape from one view, show",
                              description="Build, inspect and use category shape spaces (paper Sec. V).")
    sub = p.add_subparsers(dest="shapespace_command", metavar="ACTION", required=True)

    b = sub.add_parser("build", help="build a shape space from a category's models",
                       description="Deform the canonical model onto every training model (non-rigid CPD) and "
                                   "reduce the deformations by PCA-EM; writes one .npz file.")
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument("--category", choices=("sphere", "glass"), help="generated training set of a paper category")
    src.add_argument("--from", dest="folder", metavar="DIR",
                     help="a folder of model files (.pcd/.ply/.xyz/.pts clouds, .obj/.stl meshes)")
    b.add_argument("--canonical", metavar="STEM",
                   help="with --from: the file (name without suffix) used as canonical model (default: the first)")
    b.add_argument("--scale", type=float, default=1.0, help="with --from: factor from the files' unit to m (1.0)")
    b.add_argument("--n", type=int, help="with --category: training instances (default: the paper's 9 / 16)")
    b.add_argument("--out", required=True, metavar="FILE", help="output .npz")
    b.add_argument("--max-points", type=_positive_int, default=MAX_POINTS, metavar="N",
                   help=f"with --from: keep at most N points of each point-cloud file (default {MAX_POINTS})")
    b.add_argument("--latent-dim", type=int, default=None, help="latent dimensions (default: config, 2)")
    b.add_argument("--config", metavar="TOML", help="ShapeSpaceConfig fields as TOML")
    b.set_defaults(func=_run(_build))

    i = sub.add_parser("infer", help="infer latent shape and pose from one partial view",
                       description="Fit the shape space to an observed partial cloud (z up, metres) and write the "
                                   "reconstructed full model.")
    i.add_argument("space", metavar="FILE", help="shape space .npz")
    i.add_argument("cloud", metavar="CLOUD", help="observed cloud: .pcd/.ply/.xyz/.pts or .npy (N, 3)")
    i.add_argument("--out", required=True, metavar="RECON.ply", help="reconstructed model, as a point cloud")
    i.add_argument("--table-z", type=float, default=None, metavar="M",
                   help="height of the table the object stands on [m] (default: lowest observed point, z free)")
    i.add_argument("--rotation", choices=("yaw", "full", "none"), default=None,
                   help="pose model (default: config, yaw)")
    i.add_argument("--config", metavar="TOML", help="InferenceConfig fields as TOML")
    i.add_argument("--json", action="store_true", help="print the result as JSON")
    i.add_argument("--max-points", type=_positive_int, default=MAX_POINTS, metavar="N",
                   help=f"keep at most N points of the view (a random subset; default {MAX_POINTS})")
    i.set_defaults(func=_run(_infer))

    s = sub.add_parser("show", help="summarise a shape space; optionally draw its latent components",
                       description="Print what a shape space holds; --save draws the shapes along each component.")
    s.add_argument("space", metavar="FILE", help="shape space .npz")
    s.add_argument("--save", metavar="PNG", help="write a picture of the shapes along each component")
    s.add_argument("--std", type=float, default=2.0, help="how many standard deviations the columns span (2)")
    s.set_defaults(func=_run(_show))


def _build(args) -> int:
    from learning.errors import LearningError
    from learning.shape_space import ShapeSpace, ShapeSpaceConfig

    config = ShapeSpaceConfig.from_toml(args.config) if args.config else ShapeSpaceConfig()
    if args.latent_dim is not None:
        config = replace(config, latent_dim=args.latent_dim)
    if args.category:
        from learning import categories

        print(f"generating the {args.category} category (ray-cast model clouds) ...", file=sys.stderr)
        _, canonical = categories.canonical_model(args.category)
        make = categories.sphere_training_set if args.category == "sphere" else categories.glass_training_set
        objects, clouds = make(**({} if args.n is None else {"n": args.n}))
        names = [o.name for o in objects]
        meta = {"category": args.category, "params": [o.params for o in objects]}
    else:
        from learning.categories import load_category_folder

        names, clouds = load_category_folder(args.folder, scale=args.scale, max_points=args.max_points)
        stem = args.canonical or names[0]
        if stem not in names:
            raise LearningError(f"--canonical {stem!r} is not in {args.folder}; files: {', '.join(names)}")
        canonical = clouds[names.index(stem)]
        meta = {"category": Path(args.folder).name, "source": str(args.folder), "canonical": stem}
    space = ShapeSpace(config).fit(canonical, clouds, names=names, metadata=meta, progress=True)
    path = space.save(args.out)
    ratios = ", ".join(f"{r:.3f}" for r in space.pca_.explained_variance_ratio_)
    print(f"wrote {path}: {len(clouds)} instances, {space.canonical_.shape[0]} canonical points, latent {space.latent_dim}"
          f" (explained variance ratio {ratios}); CPD fit RMS max {space.fit_rms_m_.max() * 1000:.2f} mm")
    return 0


def _read_cloud(path, max_points: int) -> np.ndarray:
    from learning.categories import check_cloud
    from learning.point_clouds import check_extent, read_point_cloud

    points = read_point_cloud(path, max_points)
    check_cloud(points, str(path))
    check_extent(points, str(path))
    return points


def _infer(args) -> int:
    import open3d as o3d

    from learning.errors import PointCloudError
    from learning.shape_inference import InferenceConfig, infer_shape
    from learning.shape_space import ShapeSpace

    space = ShapeSpace.load(args.space)
    view = _read_cloud(args.cloud, args.max_points)
    config = InferenceConfig.from_toml(args.config) if args.config else InferenceConfig()
    if args.rotation is not None:
        config = replace(config, rotation=args.rotation)
    res = infer_shape(space, view, config, table_z_m=args.table_z)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(res.model_m))
    if not o3d.io.write_point_cloud(str(args.out), pcd):
        raise PointCloudError(f"could not write {args.out}; use a .ply/.pcd path in a writable folder")
    summary = {"latent": res.x.tolist(), "latent_std": (res.x / np.sqrt(space.explained_variance_)).tolist(),
               "R": res.R.tolist(), "t_m": res.t.tolist(), "iterations": res.iterations,
               "sigma_m": float(np.sqrt(res.sigma2_m2)), "energy": res.energy, "time_s": res.time_s,
               "converged": res.converged, "view_points": len(view), "model_points": len(res.model_m), "out": args.out}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"latent x = {np.round(res.x, 5).tolist()} ({np.round(summary['latent_std'], 2).tolist()} std)")
        print(f"t = {np.round(res.t, 4).tolist()} m, yaw/rotation = {np.round(res.rotation_params, 3).tolist()}")
        print(f"{res.iterations} iterations, sigma {summary['sigma_m'] * 1000:.2f} mm, {res.time_s * 1000:.0f} ms; "
              f"wrote {len(res.model_m)} points to {args.out}")
    return 0


def _show(args) -> int:
    from learning.shape_space import ShapeSpace

    space = ShapeSpace.load(args.space)
    meta = space.metadata_
    print(f"{args.space}: category {meta.get('category', '?')}, {len(space.latents_)} training instances, "
          f"{space.canonical_.shape[0]} canonical points ({space.canonical_dense_.shape[0]} dense), "
          f"beta {space.beta_eff_m_ * 1000:.1f} mm")
    print(f"config: {space.config}")
    for k, (var, ratio) in enumerate(zip(space.explained_variance_, space.pca_.explained_variance_ratio_)):
        print(f"  component {k}: std {np.sqrt(var):.4g}, explained variance ratio {ratio:.3f}")
    print(f"CPD fit RMS [mm]: mean {space.fit_rms_m_.mean() * 1000:.2f}, max {space.fit_rms_m_.max() * 1000:.2f}")
    if args.save:
        image = render_components(space, args.std)
        image.save(args.save)
        print(f"wrote {args.save} ({image.size[0]} x {image.size[1]} px)")
    return 0


def render_components(space, n_std: float = 2.0, cell_px: int = 220):
    """PIL image: one row per latent component, columns at -n_std, 0, +n_std standard deviations.

    Each cell is an orthographic side view (x right, z up) of the dense shape; darker = nearer
    (smaller y). All cells share one scale, so sizes compare across the grid.
    """
    from PIL import Image, ImageDraw

    K = space.latent_dim
    steps = (-n_std, 0.0, n_std)
    sd = np.sqrt(space.explained_variance_)
    shapes = [[space.dense_shape(np.eye(K)[k] * s * sd[k]) for s in steps] for k in range(K)]
    allp = np.concatenate([p for row in shapes for p in row])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[2] - lo[2])) or 1.0
    margin, label_h = 12, 18
    img = Image.new("RGB", (3 * cell_px, K * (cell_px + label_h)), "white")
    draw = ImageDraw.Draw(img)
    scale = (cell_px - 2 * margin) / span
    for k, row in enumerate(shapes):
        for j, pts in enumerate(row):
            ox, oy = j * cell_px, k * (cell_px + label_h) + label_h
            draw.text((ox + 4, oy - label_h + 3), f"component {k}: {steps[j]:+.1f} std", fill="black")
            order = np.argsort(-pts[:, 1])  # far points first, near ones drawn on top
            depth = (pts[order, 1] - lo[1]) / max(float(hi[1] - lo[1]), 1e-9)
            u = ox + margin + (pts[order, 0] - lo[0]) * scale
            v = oy + cell_px - margin - (pts[order, 2] - lo[2]) * scale
            for uu, vv, dd in zip(u, v, depth):
                g = int(40 + 170 * dd)
                draw.ellipse((uu - 1.5, vv - 1.5, uu + 1.5, vv + 1.5), fill=(g, g, 255 - g // 3))
            draw.rectangle((ox, oy, ox + cell_px - 1, oy + cell_px - 1), outline=(200, 200, 200))
    return img
