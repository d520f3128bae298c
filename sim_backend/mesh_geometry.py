"""Triangle-mesh geometry for objects: surfaces of revolution, closedness, hulls, volume
integrals and convex decomposition. Arrays: vertices (V, 3) float64 [m], faces (F, 3) int.

Volume integrals of a closed, outward-oriented mesh sum the signed tetrahedra (origin, a, b, c):
``V = sum det(M_t) / 6``, centroid ``sum det(M_t) (a + b + c) / 24 / V`` and second moment
``S = integral of x x^T dV = sum det(M_t) / 120 * M_t A M_t^T`` with ``M_t = [a b c]`` and
``A = 1 + 1 1^T``.
"""

from __future__ import annotations

import numpy as np

from sim_backend.errors import SimError
from scipy.spatial import ConvexHull, QhullError


def revolve(profile_rz: np.ndarray, n_lon: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface of revolution about z of a profile (P, 2) of (r, z) points.

    The first and last profile points must lie on the axis (r = 0): they become poles.
    Returns vertices (2 + (P-2) n_lon, 3) and outward-oriented faces (2 (P-2) n_lon, 3).
    """
    profile_rz = np.asarray(profile_rz, dtype=np.float64)
    if profile_rz[0, 0] != 0.0 or profile_rz[-1, 0] != 0.0:
        raise SimError("revolve: the profile must start and end on the axis (r = 0)")
    rings = profile_rz[1:-1]
    n_ring = len(rings)
    a = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    ring_v = np.stack([
        np.column_stack([r * np.cos(a), r * np.sin(a), np.full(n_lon, z)]) for r, z in rings
    ]).reshape(-1, 3)
    verts = np.vstack([[0.0, 0.0, profile_rz[0, 1]], ring_v, [0.0, 0.0, profile_rz[-1, 1]]])
    top = len(verts) - 1

    def idx(k, j):
        return 1 + k * n_lon + (j % n_lon)

    faces = []
    for j in range(n_lon):
        faces.append((0, idx(0, j + 1), idx(0, j)))
        for k in range(n_ring - 1):
            faces.append((idx(k, j), idx(k, j + 1), idx(k + 1, j + 1)))
            faces.append((idx(k, j), idx(k + 1, j + 1), idx(k + 1, j)))
        faces.append((top, idx(n_ring - 1, j), idx(n_ring - 1, j + 1)))
    faces = np.array(faces, dtype=np.int64)
    if volume_integrals(verts, faces)[0] < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces


def is_closed(faces: np.ndarray) -> bool:
    """True when every undirected edge is shared by exactly two faces (closed 2-manifold)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(len(counts)) and bool(np.all(counts == 2))


def convex_hull(vertices_m: np.ndarray, source: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """(hull vertices (K, 3), outward faces (F, 3)) of a point set; SimError if degenerate."""
    try:
        hull = ConvexHull(vertices_m)
    except (QhullError, ValueError) as exc:
        raise SimError(f"{source}: cannot build a convex hull (flat or degenerate geometry): {exc}") from exc
    used = np.unique(hull.simplices)
    remap = -np.ones(len(vertices_m), dtype=np.int64)
    remap[used] = np.arange(len(used))
    verts = vertices_m[used]
    faces = remap[hull.simplices]
    centre = verts.mean(axis=0)
    normals = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    flip = np.einsum("ij,ij->i", normals, verts[faces[:, 0]] - centre) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


def volume_integrals(verts: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(signed volume, centroid (3,), second moment S = integral of x x^T dV about origin (3, 3))."""
    m = np.stack([verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]], axis=2)  # (F, 3, 3) columns a b c
    det = np.linalg.det(m)
    volume = det.sum() / 6.0
    if abs(volume) < 1e-15:
        raise SimError("mesh encloses no volume (flat or open mesh)")
    com = (det[:, None] * m.sum(axis=2)).sum(axis=0) / 24.0 / volume
    a = np.ones((3, 3)) + np.eye(3)
    second = np.einsum("f,fij,jk,flk->il", det, m, a, m) / 120.0
    return float(volume), com, second


def convex_decomposition(vertices_m: np.ndarray, faces: np.ndarray, max_pieces: int = 16,
                         concavity: float = 0.05, coacd_options: dict | None = None,
                         source: str = "mesh") -> list[np.ndarray]:
    """Vertices (K_i, 3) of each convex piece of a CoACD decomposition (seed 0: reproducible)."""
    import coacd

    coacd.set_log_level("error")
    options = {"threshold": concavity, "max_convex_hull": int(max_pieces), "seed": 0, **(coacd_options or {})}
    try:
        parts = coacd.run_coacd(coacd.Mesh(np.asarray(vertices_m, float), np.asarray(faces, np.int64)), **options)
    except Exception as exc:  # CoACD raises plain RuntimeErrors from C++
        raise SimError(f"{source}: convex decomposition failed: {exc}") from exc
    pieces = [np.asarray(v, dtype=np.float64) for v, _ in parts if len(v) >= 4]
    if not pieces:
        raise SimError(f"{source}: convex decomposition produced no piece; is the mesh closed?")
    return pieces
