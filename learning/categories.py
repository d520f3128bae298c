"""The paper's object categories, generated: spheres and glasses (Sec. V-B, VI).

Each category is a canonical model (a procedural ``SimObject`` chosen as the mean instance)
and an :class:`~learning.object_generation.ObjectGenerator` whose activation Gaussian is
centred on the identity, so the mean-activation instance *is* the canonical model.

- sphere: one operation, ``scale_global`` ~ N(1, 0.2^2); diameter in [0.04, 0.12] m.
- glass: ``scale_xy`` (diameter) ~ N(1, 0.12^2), ``scale_z`` (height) ~ N(1, 0.15^2),
  ``projective_xy`` (top/bottom taper) ~ N(0, 0.08^2); diameter in [0.045, 0.10] m,
  height in [0.07, 0.18] m (what the SVH can hold).
- mug, two parts: body ``scale_xy`` ~ N(1, 0.1^2), ``scale_z`` ~ N(1, 0.12^2); handle
  ``scale_global`` ~ N(1, 0.12^2). The parts' activations set the procedural mug's
  dimensions (``make_mug``: body diameter and height; handle reach, thickness and, with the
  body height, its span), so the handle stays on the wall; width (with the handle) in
  [0.08, 0.15] m, height in [0.07, 0.13] m.

Training, test and validation sets draw from independent streams of one seed
(``SeedSequence([random_state, 0 | 1 | 2])``), so a test set never repeats a training
instance and settings tuned on the validation stream never saw a test object.
Users' own models come from :func:`load_category_folder`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from learning.cpd import as_points
from learning.errors import PointCloudError
from learning.object_generation import ObjectGenerator, Part, deform_object, max_extent, min_extent
from learning.point_clouds import ModelCloudConfig, check_extent, model_point_cloud, read_point_cloud
from sim_backend.errors import SimError
from sim_backend.objects import SimObject, load_mesh_object, make_glass, make_mug, make_sphere

CATEGORIES = ("sphere", "glass", "mug")
DESIGNS = ("random", "stratified")
CLOUD_SUFFIXES = (".pcd", ".xyz", ".pts")
MESH_SUFFIXES = (".obj", ".stl")
FOLDER_SUFFIXES = CLOUD_SUFFIXES + MESH_SUFFIXES + (".ply",)
MIN_POINTS = 10


def canonical_object(category: str) -> SimObject:
    """The canonical (mean) instance of a category."""
    if category == "sphere":
        return make_sphere(radius_m=0.04, mass_kg=0.12)
    if category == "glass":
        return make_glass()
    if category == "mug":
        return make_mug()
    raise PointCloudError(f"unknown category {category!r}; valid categories: {', '.join(CATEGORIES)}")


def category_generator(category: str) -> ObjectGenerator:
    """The operations, activation Gaussian and constraints of a category."""
    if category == "sphere":
        part = Part("object", ("scale_global",), (1.0,), np.diag([0.2**2]))
        return ObjectGenerator([part], [max_extent((0.12, 0.12, 0.12)), min_extent((0.04, 0.04, 0.04))])
    if category == "glass":
        part = Part("object", ("scale_xy", "scale_z", "projective_xy"), (1.0, 1.0, 0.0),
                    np.diag([0.12**2, 0.15**2, 0.08**2]))
        return ObjectGenerator([part], [max_extent((0.10, 0.10, 0.18)), min_extent((0.045, 0.045, 0.07))])
    if category == "mug":
        body = Part("body", ("scale_xy", "scale_z"), (1.0, 1.0), np.diag([0.1**2, 0.12**2]))
        handle = Part("handle", ("scale_global",), (1.0,), np.diag([0.12**2]))
        return ObjectGenerator([body, handle], [max_extent((0.15, 0.10, 0.13)), min_extent((0.08, 0.05, 0.07))])
    raise PointCloudError(f"unknown category {category!r}; valid categories: {', '.join(CATEGORIES)}")


def measured_params(category: str, vertices_m: np.ndarray) -> dict:
    """Dimensions measured on a mesh: sphere radius, or glass height, outer diameters, wall [m]."""
    if category == "sphere":
        return {"radius_m": float(np.ptp(vertices_m, axis=0).mean() / 2)}
    if category == "mug":
        return {"height_m": float(np.ptp(vertices_m[:, 2])), "width_m": float(np.ptp(vertices_m[:, 0]))}
    z = vertices_m[:, 2]
    r = np.hypot(vertices_m[:, 0], vertices_m[:, 1])
    h = float(z.max() - z.min())
    tol = 1e-6 * max(h, 1e-3)
    top = r[z > z.max() - tol]
    on_axis_z = z[r < tol]
    return {"height_m": h, "top_diameter_m": float(2 * top.max()),
            "bottom_diameter_m": float(2 * r[z < z.min() + tol].max()),
            "wall_m": float(top.max() - top.min()),  # horizontal wall thickness at the rim
            "bottom_m": float(on_axis_z.max() - z.min())}


def canonical_model(category: str, cloud_config: ModelCloudConfig | None = None) -> tuple[SimObject, np.ndarray]:
    """(canonical SimObject, its model cloud (N, 3)): the mean-activation instance."""
    generator = category_generator(category)
    mean = {part.name: np.asarray(part.mean, float) for part in generator.parts}
    if category == "mug":
        return _mug(mean, f"{category}_canonical"), model_point_cloud(_mug(mean, "mug_canonical"), cloud_config)
    obj = _instance(canonical_object(category), category, generator, mean, f"{category}_canonical")
    return obj, model_point_cloud(obj, cloud_config)


def generate_instances(category: str, n: int, random_state=0, stream: int = 0,
                       cloud_config: ModelCloudConfig | None = None,
                       design: str = "random", spread: float = 1.0) -> tuple[list[SimObject], list[np.ndarray]]:
    """``n`` generated instances and their model clouds, deterministic for (random_state,
    stream, design, spread). ``design``: "random" (independent draws from the activation Gaussian) or
    "stratified" (a Latin hypercube over its quantiles: each activation's n strata covered
    once, so a small training set spans the category instead of clustering at its mean).
    ``spread``: the draws' standard deviations times this (1: the category itself; > 1 a
    training set reaching the category's extremes, draws past its constraints redrawn)."""
    if n < 1:
        raise PointCloudError(f"n must be >= 1, got {n}")
    if not spread > 0:
        raise PointCloudError(f"spread must be > 0, got {spread}")
    if design not in DESIGNS:
        raise PointCloudError(f"design must be one of {', '.join(DESIGNS)}, got {design!r}")
    generator = category_generator(category)
    base = canonical_object(category)
    rng = np.random.default_rng(np.random.SeedSequence([int(random_state), int(stream)]))
    strata = generator.latin_hypercube(n, rng) if design == "stratified" else [None] * n
    objects, clouds = [], []
    kind = {0: "train", 2: "val"}.get(int(stream), "test")
    for i in range(n):
        if category == "mug":
            obj = _sample_mug(generator, rng, f"{category}_{kind}_{i:02d}", strata[i], n, spread)
        else:
            _, activations = generator.sample(base.vertices_m, rng, strata=strata[i], n_strata=n, spread=spread)
            obj = _instance(base, category, generator, activations, f"{category}_{kind}_{i:02d}")
        objects.append(obj)
        clouds.append(model_point_cloud(obj, cloud_config))
    return objects, clouds


def sphere_training_set(n: int = 9, random_state=0, cloud_config=None):
    """The paper's 9 training spheres: (objects, model clouds)."""
    return generate_instances("sphere", n, random_state, 0, cloud_config)


def glass_training_set(n: int = 16, random_state=0, cloud_config=None):
    """The paper's 16 training glasses: (objects, model clouds)."""
    return generate_instances("glass", n, random_state, 0, cloud_config)


def sphere_test_set(n: int = 4, random_state=0, cloud_config=None):
    """Novel spheres (a stream independent of the training set's)."""
    return generate_instances("sphere", n, random_state, 1, cloud_config)


def glass_test_set(n: int = 7, random_state=0, cloud_config=None):
    """Novel glasses (a stream independent of the training set's)."""
    return generate_instances("glass", n, random_state, 1, cloud_config)


def _instance(base: SimObject, category: str, generator: ObjectGenerator, activations: dict, name: str) -> SimObject:
    """``base`` (the category's canonical object) deformed by ``activations``, with measured sizes."""
    obj = deform_object(base, generator, activations, name)
    params = dict(obj.params, **measured_params(category, obj.vertices_m))
    return SimObject(obj.name, obj.category, params, obj.vertices_m, obj.faces, obj.mass_kg, obj.friction,
                     obj.collision)


def _mug(activations: dict, name: str) -> SimObject:
    """The procedural mug of the parts' activations (see the module docstring)."""
    s_xy, s_z = (float(a) for a in activations["body"])
    s_h = float(activations["handle"][0])
    base = make_mug()
    p = base.params
    height = p["height_m"] * s_z
    obj = make_mug(height_m=height, diameter_m=p["diameter_m"] * s_xy,
                   handle_height_m=min(p["handle_height_m"] * s_z * s_h, 0.8 * height),
                   handle_reach_m=p["handle_reach_m"] * s_h, handle_thickness_m=p["handle_thickness_m"] * s_h,
                   mass_kg=base.mass_kg * s_xy**2 * s_z)
    params = dict(obj.params, activations={k: [float(x) for x in v] for k, v in activations.items()},
                  **measured_params("mug", obj.vertices_m))
    return SimObject(name, "mug", params, obj.vertices_m, obj.faces, obj.mass_kg, obj.friction, obj.collision)


def _sample_mug(generator: ObjectGenerator, rng, name: str, strata: dict | None = None, n_strata: int = 0,
                spread: float = 1.0) -> SimObject:
    """One mug meeting the generator's constraints (the parts' activations drawn together,
    within ``strata`` when given)."""
    for _ in range(generator.max_tries):
        activations = generator.sample_activations(rng, strata, n_strata, spread)
        try:
            obj = _mug(activations, name)
        except SimError:
            generator._reject("degenerate mug")
            continue
        failed = [c.name for c in generator.constraints if not c(obj.vertices_m)]
        if not failed:
            return obj
        for c in failed:
            generator._reject(c)
    raise PointCloudError(f"no mug met the constraints in {generator.max_tries} tries: {generator.rejections_}")


# ===================================================================== users' folders
def load_category_folder(path, cloud_config: ModelCloudConfig | None = None, scale: float = 1.0,
                         max_points: int | None = None) -> tuple[list[str], list[np.ndarray]]:
    """(file stems, clouds (N_i, 3)) of every model file in a folder, sorted by name.

    Point clouds (.pcd/.xyz/.pts, .ply without faces) are read as they are; meshes
    (.obj/.stl, .ply with faces) are ray-cast like the generated models. ``scale`` converts
    the files' unit to m. Raises ``PointCloudError`` naming the file when one is
    unreadable, empty or degenerate (< 10 points, or all points on a line or a plane).
    """
    folder = Path(path)
    if not folder.is_dir():
        raise PointCloudError(f"category folder {folder} does not exist or is not a folder")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FOLDER_SUFFIXES)
    if not files:
        raise PointCloudError(f"category folder {folder} holds no model files; expected {', '.join(FOLDER_SUFFIXES)}")
    names, clouds = [], []
    for file in files:
        clouds.append(load_model_file(file, cloud_config, scale, max_points))
        names.append(file.stem)
    return names, clouds


def load_model_file(path, cloud_config: ModelCloudConfig | None = None, scale: float = 1.0,
                    max_points: int | None = None) -> np.ndarray:
    """The model cloud (N, 3) of one point-cloud or mesh file (see :func:`load_category_folder`)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in MESH_SUFFIXES or (suffix == ".ply" and _ply_has_faces(path)):
        try:
            obj = load_mesh_object(path, scale=scale)
        except SimError as exc:
            raise PointCloudError(str(exc)) from exc
        points = model_point_cloud(obj, cloud_config)
    elif suffix in CLOUD_SUFFIXES or suffix == ".ply":
        points = read_point_cloud(path, max_points) * scale
    else:
        raise PointCloudError(f"{path}: suffix {suffix!r} unsupported; expected one of {', '.join(FOLDER_SUFFIXES)}")
    check_cloud(points, str(path))
    check_extent(points, str(path))
    return points


def check_cloud(points: np.ndarray, source: str) -> None:
    """PointCloudError unless points (N, 3) are finite, N >= 10, and span three dimensions."""
    points = as_points(points, source, dims=3, min_points=0)  # shape and finiteness
    if len(points) < MIN_POINTS:
        raise PointCloudError(f"{source}: {len(points)} points; a model needs at least {MIN_POINTS}")
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[2] < 1e-6 * s[0]:
        shape = "collinear" if s[1] < 1e-6 * max(s[0], 1e-300) else "coplanar"
        raise PointCloudError(f"{source}: the points are degenerate (all {shape}); a model must span 3-D")


def _ply_has_faces(path: Path) -> bool:
    """True when a .ply header declares a non-empty face element."""
    try:
        with open(path, "rb") as f:
            header = f.read(4096).split(b"end_header")[0]
    except OSError as exc:
        raise PointCloudError(f"{path}: cannot read the file: {exc}") from exc
    for line in header.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == b"element" and parts[1] == b"face":
            return int(parts[2]) > 0
    return False
