"""Graspable objects for the simulation: procedural spheres, cylinders and drinking glasses, user meshes.

Every object is a :class:`SimObject`: a closed triangle mesh (the visual and the source of
point clouds), a set of convex collision geoms MuJoCo grasps stably, a mass and a friction.
Object frame: origin at the centre of the object's bottom (the point resting on the table),
z up.

- sphere: collision is one sphere primitive.
- cylinder: solid; standing (axis z, collision one cylinder primitive; short ones are
  disks) or lying on its side (axis y, collision the convex prism of its mesh).
- glass: a hollow tapered cylinder. Its wall is a ring of ``n_segments`` convex pieces (the
  hull of an annular sector of the wall, 8 corners each) and its bottom is a convex plate,
  so fingers can enter the glass; it is never a solid convex hull.
- mug: a straight glass (the body) with a handle on its -x side, the handle a chain of
  convex pieces (hulls of consecutive square cross-sections along a half ellipse).
- user mesh (.obj/.stl/.ply): collision is its convex hull, or on request a CoACD convex
  decomposition (for hollow shapes: cups, bowls, handles).

Inertia comes from the closed mesh as a solid of uniform density ``rho = m / V``:
``I = rho * (tr(S) * 1 - S)`` with ``S`` the second moment about the centre of mass
(``sim_backend.mesh_geometry.volume_integrals``). A mesh that is not closed uses its convex
hull instead.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from sim_backend.errors import SimError
from sim_backend.mesh_files import check_file
from sim_backend.mesh_geometry import convex_decomposition, convex_hull, is_closed, revolve, volume_integrals

OBJECT_NAMES = ("sphere", "glass", "cylinder", "mug")
MESH_SUFFIXES = (".obj", ".stl", ".ply")


@dataclass(frozen=True)
class CollisionGeom:
    """One convex collision geom in the object frame.

    ``kind`` is ``"sphere"`` (size = (radius,)), ``"cylinder"`` (size = (radius, half height))
    or ``"mesh"`` (``vertices_m`` (K, 3): MuJoCo collides with their convex hull).
    """

    kind: str
    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    size: tuple[float, ...] = ()
    vertices_m: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class SimObject:
    """An object: mesh ``vertices_m`` (V, 3) / ``faces`` (F, 3), collision geoms, mass, friction."""

    name: str
    category: str
    params: dict
    vertices_m: np.ndarray
    faces: np.ndarray
    mass_kg: float
    friction: float
    collision: tuple[CollisionGeom, ...] = field(default=())

    # ----------------------------------------------------------------- mass properties
    def mass_properties(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre of mass (3,) m, inertia about it (3, 3) kg m^2) for ``mass_kg``."""
        verts, faces = self.vertices_m, self.faces
        if not is_closed(faces):
            verts, faces = convex_hull(self.vertices_m)
        volume, com, second = volume_integrals(verts, faces)
        rho = self.mass_kg / volume
        s_com = second - volume * np.outer(com, com)
        inertia = rho * (np.trace(s_com) * np.eye(3) - s_com)
        return com, (inertia + inertia.T) / 2

    def volume_m3(self) -> float:
        """Enclosed volume of the (closed) mesh [m^3]."""
        return volume_integrals(self.vertices_m, self.faces)[0]

    # ----------------------------------------------------------------- MJCF
    def _prefix(self, prefix: str | None) -> str:
        return prefix if prefix is not None else f"obj_{self.name}"

    def mjcf_assets(self, prefix: str | None = None) -> str:
        """``<asset>`` children: the visual mesh and every convex collision mesh."""
        p = self._prefix(prefix)
        lines = [
            f'<mesh name="{p}_visual" vertex="{_fmt(self.vertices_m)}" face="{_fmt_int(self.faces)}"/>'
        ]
        for i, geom in enumerate(self.collision):
            if geom.kind == "mesh":
                lines.append(f'<mesh name="{p}_col{i}" vertex="{_fmt(geom.vertices_m)}"/>')
        return "\n".join(lines)

    def mjcf_body(
        self, pos_m=(0.0, 0.0, 0.0), body_name: str = "object", prefix: str | None = None
    ) -> str:
        """A ``<body>`` with a free joint, collision geoms, a visual mesh and its inertial."""
        p = self._prefix(prefix)
        com, inertia = self.mass_properties()
        full = (inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])
        friction = f"{self.friction:.6g} 0.005 0.0001"
        lines = [
            f'<body name="{body_name}" pos="{_fmt(np.asarray(pos_m, float))}">',
            "  <freejoint/>",
            f'  <inertial pos="{_fmt(com)}" mass="{self.mass_kg:.9g}" fullinertia="{_fmt(np.array(full))}"/>',
        ]
        for i, geom in enumerate(self.collision):
            common = f'name="{body_name}_col{i}" friction="{friction}" condim="4" group="3" rgba="0.8 0.4 0.2 0.3"'
            if geom.kind == "mesh":
                lines.append(f'  <geom type="mesh" mesh="{p}_col{i}" {common}/>')
            elif geom.kind in ("sphere", "cylinder"):
                lines.append(
                    f'  <geom type="{geom.kind}" pos="{_fmt(np.array(geom.pos_m))}" '
                    f'size="{_fmt(np.array(geom.size))}" {common}/>'
                )
            else:
                raise SimError(f"collision geom kind {geom.kind!r} unknown; expected sphere, cylinder or mesh")
        lines.append(
            f'  <geom name="{body_name}_visual" type="mesh" mesh="{p}_visual" contype="0" conaffinity="0" '
            'group="1" mass="0" rgba="0.7 0.8 0.9 0.6"/>'
        )
        lines.append("</body>")
        return "\n".join(lines)


# ===================================================================== procedural objects
def make_sphere(
    radius_m: float = 0.035, mass_kg: float = 0.1, friction: float = 1.0, n_lat: int = 24, n_lon: int = 48
) -> SimObject:
    """A sphere of ``radius_m`` resting on its bottom point; UV mesh (n_lat, n_lon)."""
    _check_positive(radius_m=radius_m, mass_kg=mass_kg, friction=friction)
    phi = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    profile = np.column_stack([radius_m * np.cos(phi), radius_m * (1.0 + np.sin(phi))])
    profile[0, 0] = profile[-1, 0] = 0.0
    verts, faces = revolve(profile, n_lon)
    col = (CollisionGeom("sphere", (0.0, 0.0, radius_m), (radius_m,)),)
    return SimObject("sphere", "sphere", {"radius_m": radius_m}, verts, faces, mass_kg, friction, col)


def make_cylinder(
    radius_m: float = 0.03, height_m: float = 0.12, lying: bool = False, mass_kg: float = 0.1,
    friction: float = 1.0, n_lon: int = 32,
) -> SimObject:
    """A solid cylinder of ``radius_m`` and length ``height_m``: standing on its base (axis z),
    or ``lying`` on its side with the axis along y (across the fingers of a palm-down hand)."""
    _check_positive(radius_m=radius_m, height_m=height_m, mass_kg=mass_kg, friction=friction)
    profile = np.array([[0.0, 0.0], [radius_m, 0.0], [radius_m, height_m], [0.0, height_m]])
    verts, faces = revolve(profile, n_lon)
    params = {"radius_m": radius_m, "height_m": height_m, "lying": bool(lying)}
    if not lying:
        col = (CollisionGeom("cylinder", (0.0, 0.0, height_m / 2), (radius_m, height_m / 2)),)
        return SimObject("cylinder", "cylinder", params, verts, faces, mass_kg, friction, col)
    # rotate +90 deg about x (z -> -y... y -> z), centre the axis at y = 0, rest on z = 0
    verts = np.column_stack([verts[:, 0], -verts[:, 2] + height_m / 2, verts[:, 1] + radius_m])
    col = (CollisionGeom("mesh", vertices_m=verts.copy()),)
    return SimObject("cylinder", "cylinder", params, verts, faces, mass_kg, friction, col)


def make_glass(
    height_m: float = 0.12,
    top_diameter_m: float = 0.075,
    bottom_diameter_m: float = 0.06,
    wall_m: float = 0.004,
    mass_kg: float = 0.15,
    friction: float = 1.0,
    bottom_m: float | None = None,
    n_segments: int = 16,
    n_lon: int = 64,
) -> SimObject:
    """A drinking glass: tapered wall of horizontal thickness ``wall_m``, closed bottom.

    Outer radius ``r(z) = r_b + (r_t - r_b) z / h``; inner radius ``r(z) - wall_m`` above the
    bottom plate of thickness ``bottom_m`` (default ``wall_m``).
    """
    bottom_m = wall_m if bottom_m is None else bottom_m
    _check_positive(height_m=height_m, top_diameter_m=top_diameter_m, bottom_diameter_m=bottom_diameter_m,
                    wall_m=wall_m, bottom_m=bottom_m, mass_kg=mass_kg, friction=friction)
    r_t, r_b = top_diameter_m / 2, bottom_diameter_m / 2
    if wall_m >= min(r_t, r_b):
        raise SimError(f"glass wall_m={wall_m} must be less than the smaller radius {min(r_t, r_b)} m")
    if bottom_m >= height_m:
        raise SimError(f"glass bottom_m={bottom_m} must be less than height_m={height_m}")
    if n_segments < 6:
        raise SimError(f"glass n_segments={n_segments} must be >= 6 for a stable wall")

    def r_out(z):
        return r_b + (r_t - r_b) * z / height_m

    profile = np.array([
        [0.0, 0.0], [r_b, 0.0], [r_t, height_m], [r_t - wall_m, height_m],
        [r_out(bottom_m) - wall_m, bottom_m], [0.0, bottom_m],
    ])
    verts, faces = revolve(profile, n_lon)
    # wall: hull of each annular sector (chords slightly inside the round visual wall)
    col = []
    th = np.linspace(0.0, 2 * np.pi, n_segments + 1)
    for a0, a1 in zip(th[:-1], th[1:]):
        corners = []
        for a in (a0, a1):
            c, s = np.cos(a), np.sin(a)
            for z in (0.0, height_m):
                for r in (r_out(z), r_out(z) - wall_m):
                    corners.append((r * c, r * s, z))
        col.append(CollisionGeom("mesh", vertices_m=np.array(corners)))
    disk_r = min(r_b, r_out(bottom_m)) - wall_m / 2  # bottom plate: a convex prism inside the wall
    rim = np.column_stack([disk_r * np.cos(th[:-1]), disk_r * np.sin(th[:-1])])
    plate = np.vstack([np.column_stack([rim, np.full(n_segments, z)]) for z in (0.0, bottom_m)])
    col.append(CollisionGeom("mesh", vertices_m=plate))
    params = {"height_m": height_m, "top_diameter_m": top_diameter_m, "bottom_diameter_m": bottom_diameter_m,
              "wall_m": wall_m, "bottom_m": bottom_m}
    return SimObject("glass", "glass", params, verts, faces, mass_kg, friction, tuple(col))


def on_stand(obj: SimObject, height_m: float, stand_radius_m: float = 0.003, base_radius_m: float = 0.03) -> SimObject:
    """``obj`` raised by ``height_m`` on a rigid stand, part of the same body and massless
    (the inertial stays the object's): a post of ``stand_radius_m`` under its centre on a
    3 mm base plate of ``base_radius_m``. Holds small objects up from the table, so that
    the fingers can close under them; not in the visual mesh."""
    _check_positive(height_m=height_m, stand_radius_m=stand_radius_m, base_radius_m=base_radius_m)
    up = np.array([0.0, 0.0, height_m])
    col = tuple(replace(g, pos_m=tuple(np.asarray(g.pos_m) + up),
                        vertices_m=None if g.vertices_m is None else g.vertices_m + up) for g in obj.collision)
    stand = (CollisionGeom("cylinder", (0.0, 0.0, height_m / 2), (stand_radius_m, height_m / 2)),
             CollisionGeom("cylinder", (0.0, 0.0, 0.0015), (base_radius_m, 0.0015)))
    return SimObject(obj.name, obj.category, {**obj.params, "stand_m": height_m}, obj.vertices_m + up, obj.faces,
                     obj.mass_kg, obj.friction, (*col, *stand))


def make_mug(height_m: float = 0.095, diameter_m: float = 0.08, wall_m: float = 0.005,
             handle_height_m: float = 0.06, handle_reach_m: float = 0.03, handle_thickness_m: float = 0.012,
             mass_kg: float = 0.25, friction: float = 1.0, n_handle: int = 6) -> SimObject:
    """A mug: a straight hollow body (``make_glass`` with equal diameters) and a handle on
    its -x side spanning ``handle_height_m`` about mid height, ``handle_reach_m`` out from the
    wall, of square section ``handle_thickness_m``. Handle pieces overlap the wall by half a
    thickness, so the two parts are one rigid object."""
    _check_positive(handle_height_m=handle_height_m, handle_reach_m=handle_reach_m,
                    handle_thickness_m=handle_thickness_m)
    if handle_height_m + handle_thickness_m >= height_m:
        raise SimError(f"mug handle_height_m={handle_height_m} (+ thickness) must be less than height_m={height_m}")
    body = make_glass(height_m, diameter_m, diameter_m, wall_m, mass_kg, friction)
    r, zc, w = diameter_m / 2, height_m / 2, handle_thickness_m / 2
    theta = np.linspace(0.0, np.pi, n_handle + 1)
    centre = np.column_stack([-(r - w + handle_reach_m * np.sin(theta)), np.zeros_like(theta),
                              zc - handle_height_m / 2 * np.cos(theta)])
    pieces, verts, faces = [], [body.vertices_m], [body.faces]
    offset = len(body.vertices_m)
    for a, b in zip(centre[:-1], centre[1:]):
        corners = np.array([p + [dx, dy, dz] for p in (a, b) for dx in (-w, w) for dy in (-w, w) for dz in (-w, w)])
        hv, hf = convex_hull(corners, source="mug handle")
        pieces.append(CollisionGeom("mesh", vertices_m=hv))
        verts.append(hv)
        faces.append(hf + offset)
        offset += len(hv)
    params = {"height_m": height_m, "diameter_m": diameter_m, "wall_m": wall_m, "handle_height_m": handle_height_m,
              "handle_reach_m": handle_reach_m, "handle_thickness_m": handle_thickness_m}
    return SimObject("mug", "mug", params, np.vstack(verts), np.vstack(faces), mass_kg, friction,
                     body.collision + tuple(pieces))


# ===================================================================== user meshes
COLLISION_MODES = ("hull", "decompose")


def load_mesh_object(path, mass_kg: float = 0.1, friction: float = 1.0, scale: float = 1.0,
                     collision: str = "hull", max_pieces: int = 16, concavity: float = 0.05,
                     coacd_options: dict | None = None) -> SimObject:
    """Load a .obj/.stl/.ply triangle mesh (units: m after ``scale``).

    ``collision="hull"``: one convex hull (fast; fills cavities). ``collision="decompose"``:
    approximate convex decomposition with CoACD into at most ``max_pieces`` convex pieces of
    concavity ``<= concavity`` (relative to the mesh size; seconds per mesh), so cups and
    handles stay open; ``coacd_options`` go to ``coacd.run_coacd``. The mesh is moved so that
    its bottom centre (bounding-box centre in x, y; lowest z) is the origin. Raises
    ``SimError`` naming the file when it is missing, unreadable, empty or degenerate.
    """
    if collision not in COLLISION_MODES:
        raise SimError(f"collision={collision!r} unknown; expected one of {', '.join(COLLISION_MODES)}")
    verts, faces = read_mesh(path)
    _check_positive(mass_kg=mass_kg, friction=friction, scale=scale)
    verts = verts * scale
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    verts = verts - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    if collision == "hull":
        pieces = [convex_hull(verts, source=str(path))[0]]
    else:
        pieces = convex_decomposition(verts, faces, max_pieces, concavity, coacd_options, source=str(path))
    col = tuple(CollisionGeom("mesh", vertices_m=piece) for piece in pieces)
    params = {"path": str(path), "scale": scale, "collision": collision}
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(path).stem)  # safe inside MJCF names
    return SimObject(name, "mesh", params, verts, faces, mass_kg, friction, col)


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a mesh file, via open3d."""
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SimError(f"mesh file {path}: suffix {path.suffix!r} unsupported; expected one of {MESH_SUFFIXES}")
    if not path.is_file():
        raise SimError(f"mesh file {path} does not exist; give the path of a .obj/.stl/.ply file")
    check_file(path)  # a truncated file or a lying header: a clear error before open3d allocates
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(path))
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.triangles, dtype=np.int64)
    if len(verts) == 0 or len(faces) == 0:
        raise SimError(f"mesh file {path} is unreadable or has no triangles "
                       f"({len(verts)} vertices, {len(faces)} faces); export it as a triangle mesh")
    if not np.all(np.isfinite(verts)):
        raise SimError(f"mesh file {path} has non-finite vertex coordinates")
    return verts, faces


def make_object(name: str, **params) -> SimObject:
    """``make_sphere``/``make_glass``/``make_cylinder`` by name, or ``load_mesh_object`` for a mesh path."""
    if name == "sphere":
        return make_sphere(**params)
    if name == "cylinder":
        return make_cylinder(**params)
    if name == "glass":
        return make_glass(**params)
    if name == "mug":
        return make_mug(**params)
    if Path(name).suffix.lower() in MESH_SUFFIXES:
        return load_mesh_object(name, **params)
    raise SimError(f"unknown object {name!r}; valid names: {', '.join(OBJECT_NAMES)} "
                   f"or the path of a mesh file ({'/'.join(MESH_SUFFIXES)})")


def _check_positive(**values: float) -> None:
    for key, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise SimError(f"{key} must be a positive finite number, got {value!r}")


def _fmt(a: np.ndarray) -> str:
    return " ".join(f"{x:.9g}" for x in np.asarray(a, dtype=np.float64).ravel())


def _fmt_int(a: np.ndarray) -> str:
    return " ".join(str(int(x)) for x in np.asarray(a).ravel())
