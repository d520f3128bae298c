"""Model point clouds: ray-cast a mesh from viewpoints on a tessellated sphere, merge, downsample.

Viewpoints are the vertices of an icosahedron subdivided ``n_subdivisions`` times (12, 42,
162, ... views) at ``distance_factor`` times the mesh's bounding radius from its
bounding-box centre; each view is a pinhole camera looking at that centre whose field of
view just covers the bounding sphere. Hits of all views are merged and reduced by a voxel
grid filter (one averaged point per occupied ``voxel_m`` cube), as in the paper (Sec. VI).
"""

from __future__ import annotations

import logging
import tokenize
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hardware import config as hardware_config
from learning.errors import PointCloudError
from sim_backend.errors import SimError
from sim_backend.mesh_files import check_file

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ModelCloudConfig:
    """Ray-casting of model clouds.

    voxel_m: voxel grid edge of the final downsampling [m] (0.005).
    n_subdivisions: icosphere subdivisions of the viewpoint sphere: 1 gives 42 views.
    resolution_px: width and height of each virtual view [pixel] (128).
    distance_factor: camera distance / bounding radius of the mesh (3.0).
    """

    voxel_m: float = 0.005
    n_subdivisions: int = 1
    resolution_px: int = 128
    distance_factor: float = 3.0

    @classmethod
    def from_toml(cls, path) -> "ModelCloudConfig":
        return config_from_toml(cls, path)


def config_from_toml(cls, path, error: type[Exception] = PointCloudError):
    """A learning config dataclass from a TOML file of its fields (``hardware.config``),
    errors raised as ``error`` (default ``PointCloudError``, for the point-cloud configs)."""
    return hardware_config.config_from_toml(cls, path, error=error)


def viewpoints_on_sphere(n_subdivisions: int = 1) -> np.ndarray:
    """Unit directions (K, 3) of a subdivided icosahedron: K = 10 * 4**n + 2."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_icosahedron(radius=1.0)
    if n_subdivisions > 0:
        mesh = mesh.subdivide_midpoint(number_of_iterations=int(n_subdivisions))
    v = np.asarray(mesh.vertices, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3), faces (F, 3)) of a SimObject, an open3d TriangleMesh or a (V, F) pair."""
    if hasattr(mesh, "vertices_m"):
        return np.asarray(mesh.vertices_m, float), np.asarray(mesh.faces, np.int64)
    if hasattr(mesh, "triangles"):
        return np.asarray(mesh.vertices, float), np.asarray(mesh.triangles, np.int64)
    vertices, faces = mesh
    return np.asarray(vertices, float), np.asarray(faces, np.int64)


def raycasting_scene(vertices_m: np.ndarray, faces: np.ndarray):
    """An open3d ``RaycastingScene`` holding one triangle mesh."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices_m, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
    )
    return scene


def cast(scene, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hit points (..., 3), hit mask (...)) of rays (..., 6) = (origin, direction)."""
    import open3d as o3d

    t_hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t_hit)
    points = rays[..., :3] + np.where(hit, t_hit, 0.0)[..., None] * rays[..., 3:]
    return points, hit


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Voxel grid filter: the mean of the points in each occupied cube of edge ``voxel_m``."""
    import open3d as o3d

    if voxel_m <= 0:
        return np.asarray(points, dtype=np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    return np.asarray(pcd.voxel_down_sample(float(voxel_m)).points, dtype=np.float64)


def model_point_cloud(mesh, config: ModelCloudConfig | None = None) -> np.ndarray:
    """Point cloud (N, 3) float64 [m] of a mesh (SimObject, open3d mesh or (V, F) pair).

    Only surfaces visible from some viewpoint are sampled (e.g. a glass's inside is seen
    from the views above it); the result is in the mesh's own frame.
    """
    import open3d as o3d

    config = config or ModelCloudConfig()
    vertices, faces = mesh_arrays(mesh)
    if len(vertices) == 0 or len(faces) == 0:
        raise PointCloudError("model_point_cloud: the mesh is empty (no vertices or no faces)")
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo) / 2)
    if radius <= 0:
        raise PointCloudError("model_point_cloud: the mesh has zero extent")
    scene = raycasting_scene(vertices, faces)
    distance = config.distance_factor * radius
    fov_deg = float(np.degrees(2 * np.arcsin(1.0 / config.distance_factor)) * 1.1)
    clouds = []
    for direction in viewpoints_on_sphere(config.n_subdivisions):
        eye = centre + distance * direction
        up = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            fov_deg=fov_deg,
            center=o3d.core.Tensor(centre.astype(np.float32)),
            eye=o3d.core.Tensor(eye.astype(np.float32)),
            up=o3d.core.Tensor(up.astype(np.float32)),
            width_px=config.resolution_px,
            height_px=config.resolution_px,
        ).numpy().astype(np.float64)
        points, hit = cast(scene, rays)
        clouds.append(points[hit])
    merged = np.concatenate(clouds)
    return voxel_downsample(merged, config.voxel_m)


#: Largest object extent (bounding-box diagonal) a hand grasps [m]: more means other units.
MAX_EXTENT_M = 1.0
#: Smallest [m]: less is a speck, or a file in km.
MIN_EXTENT_M = 0.005
#: Default bound on the points a command keeps from one file (more are subsampled).
MAX_POINTS = 200_000


def read_point_cloud(path, max_points: int | None = MAX_POINTS) -> np.ndarray:
    """Points (N, 3) float64 of a .pcd/.ply/.xyz/.pts/.npy point cloud file.

    The file's structure is checked first (``sim_backend.mesh_files``: a header may not
    declare more than the file holds), so memory stays bounded by the file size; then the
    points must be finite, and more than ``max_points`` are subsampled (``limit_points``).
    ``PointCloudError`` naming the file otherwise."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise PointCloudError(f"point cloud file {path} does not exist")
    if path.suffix.lower() == ".npy":
        points = read_npy_points(path)
    else:
        try:
            check_file(path)
        except SimError as exc:
            raise PointCloudError(str(exc)) from None
        points = np.asarray(o3d.io.read_point_cloud(str(path)).points, dtype=np.float64)
        if len(points) == 0:
            raise PointCloudError(f"point cloud file {path} is unreadable or holds no points")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise PointCloudError(f"{path}: {int(bad.sum())} of {len(points)} points have NaN/inf coordinates")
    return limit_points(points, max_points, str(path))


def read_npy_points(path) -> np.ndarray:
    """(N, 3) float64 of a .npy file, its shape checked before the data is read."""
    path = Path(path)
    try:
        arr = np.load(path, allow_pickle=False, mmap_mode="r")
    except (OSError, ValueError, EOFError, SyntaxError, TypeError, tokenize.TokenError) as exc:  # a damaged header
        raise PointCloudError(f"{path}: cannot read it as a .npy array: {exc or type(exc).__name__}") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.dtype.kind not in "fiu":
        raise PointCloudError(f"{path}: expected an (N, 3) array of numbers, got shape {arr.shape} {arr.dtype}")
    return np.array(arr, dtype=np.float64)


def limit_points(points: np.ndarray, max_points: int | None, source: str) -> np.ndarray:
    """At most ``max_points`` of ``points``: a uniform random subset (seed 0, order kept)."""
    if max_points is None or len(points) <= max_points:
        return points
    if max_points < 1:
        raise PointCloudError(f"max_points must be >= 1, got {max_points}")
    keep = np.sort(np.random.default_rng(0).choice(len(points), size=int(max_points), replace=False))
    log.warning("%s: %d points, kept a random %d (--max-points)", source, len(points), max_points)
    return points[keep]


def check_extent(points: np.ndarray, source: str) -> None:
    """``PointCloudError`` unless the bounding-box diagonal is within [MIN_EXTENT_M,
    MAX_EXTENT_M]: a cloud in millimetres (extent ~100) says so instead of "converging"."""
    extent = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    if extent > MAX_EXTENT_M:
        raise PointCloudError(f"{source}: the points span {extent:.3g} (bounding-box diagonal), more than an object "
                              f"a hand grasps ({MAX_EXTENT_M} m); coordinates must be metres (mm? use --scale 0.001)")
    if extent < MIN_EXTENT_M:
        raise PointCloudError(f"{source}: the points span only {extent:.3g} m (< {MIN_EXTENT_M} m); coordinates "
                              "must be metres")
