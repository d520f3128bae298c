"""Objects: closed meshes with the requested dimensions, MJCF that compiles, stable rest."""

import mujoco
import numpy as np
import pytest

from sim_backend.errors import SimError
from sim_backend.mesh_geometry import is_closed
from sim_backend.objects import (
    OBJECT_NAMES,
    load_mesh_object,
    make_glass,
    make_object,
    make_sphere,
)


def world_xml(obj, pos_m=(0.0, 0.0, 0.02), extra_assets="", extra_bodies="") -> str:
    return f"""<mujoco>
  <option timestep="0.002"/>
  <asset>{obj.mjcf_assets()}{extra_assets}</asset>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    {obj.mjcf_body(pos_m=pos_m)}
    {extra_bodies}
  </worldbody>
</mujoco>"""


def settle(xml: str, duration_s: float = 2.0) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for _ in range(int(duration_s / model.opt.timestep)):
        mujoco.mj_step(model, data)
    warnings = [int(w.number) for w in data.warning]
    assert sum(warnings) == 0, f"MuJoCo warnings: {warnings}"
    return model, data


def glass_volume(h, d_t, d_b, w, t_b) -> float:
    def frustum(r1, r2, hh):
        return np.pi * hh / 3 * (r1 * r1 + r1 * r2 + r2 * r2)

    r_t, r_b = d_t / 2, d_b / 2
    r_in_b = r_b + (r_t - r_b) * t_b / h - w
    return frustum(r_b, r_t, h) - frustum(r_in_b, r_t - w, h - t_b)


def test_sphere_mesh_closed_volume_and_inertia():
    s = make_sphere(radius_m=0.04, mass_kg=0.2)
    assert is_closed(s.faces)
    assert s.volume_m3() == pytest.approx(4 / 3 * np.pi * 0.04**3, rel=0.01)
    assert s.vertices_m[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert s.vertices_m[:, 2].max() == pytest.approx(0.08, rel=1e-9)
    com, inertia = s.mass_properties()
    np.testing.assert_allclose(com, [0, 0, 0.04], atol=1e-9)
    np.testing.assert_allclose(np.diag(inertia), 0.4 * 0.2 * 0.04**2, rtol=0.02)
    np.testing.assert_allclose(inertia - np.diag(np.diag(inertia)), 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "h, d_t, d_b, w", [(0.12, 0.075, 0.06, 0.004), (0.09, 0.06, 0.07, 0.003), (0.15, 0.08, 0.05, 0.005)]
)
def test_glass_mesh_dimensions_and_volume(h, d_t, d_b, w):
    g = make_glass(height_m=h, top_diameter_m=d_t, bottom_diameter_m=d_b, wall_m=w)
    assert is_closed(g.faces)
    v = g.vertices_m
    r = np.hypot(v[:, 0], v[:, 1])
    assert v[:, 2].max() - v[:, 2].min() == pytest.approx(h, rel=0.01)
    assert 2 * r[np.isclose(v[:, 2], h)].max() == pytest.approx(d_t, rel=0.01)
    assert 2 * r[np.isclose(v[:, 2], 0.0)].max() == pytest.approx(d_b, rel=0.01)
    assert g.volume_m3() == pytest.approx(glass_volume(h, d_t, d_b, w, w), rel=0.01)
    # hollow: the volume is the wall's, far less than the solid frustum's
    assert g.volume_m3() < 0.3 * np.pi * h / 3 * (d_t**2 + d_t * d_b + d_b**2) / 4


def test_glass_collision_is_a_ring_of_convex_pieces():
    g = make_glass(n_segments=12)
    assert all(c.kind == "mesh" for c in g.collision)
    *wall, plate = g.collision
    assert len(wall) == 12
    assert plate.vertices_m[:, 2].max() == pytest.approx(g.params["bottom_m"])
    for piece in wall:  # each piece lies in the wall band, never near the axis
        r = np.hypot(piece.vertices_m[:, 0], piece.vertices_m[:, 1])
        assert r.min() > 0.03 - 0.004 - 1e-9


@pytest.mark.parametrize("factory", [make_sphere, make_glass])
def test_dropped_object_rests_upright_without_warnings(factory):
    obj = factory()
    model, data = settle(world_xml(obj, pos_m=(0.0, 0.0, 0.03)))
    assert model.body_mass[1] == pytest.approx(obj.mass_kg)
    z_axis = np.zeros(9)
    mujoco.mju_quat2Mat(z_axis, data.qpos[3:7])
    assert z_axis.reshape(3, 3)[2, 2] > 0.999  # upright
    assert abs(data.qpos[2]) < 1e-3  # bottom on the floor
    assert np.linalg.norm(data.qvel) < 1e-3  # at rest


def test_glass_is_hollow_a_ball_falls_inside():
    g = make_glass()
    ball = '<body name="ball" pos="0 0 0.2"><freejoint/><geom type="sphere" size="0.01" mass="0.01"/></body>'
    _, data = settle(world_xml(g, pos_m=(0, 0, 0), extra_bodies=ball))
    ball_z = data.qpos[7 + 2]
    assert ball_z == pytest.approx(g.params["bottom_m"] + 0.01, abs=1e-3)  # on the inner bottom, not the rim


def test_make_object_by_name_and_unknown_name():
    assert make_object("glass", height_m=0.1).params["height_m"] == 0.1
    assert make_object("sphere", radius_m=0.02).params["radius_m"] == 0.02
    assert make_object("mug", handle_reach_m=0.025).params["handle_reach_m"] == 0.025
    with pytest.raises(SimError, match="sphere, glass, cylinder, mug"):
        make_object("teapot")
    assert OBJECT_NAMES == ("sphere", "glass", "cylinder", "mug")


@pytest.mark.parametrize("kwargs", [{"wall_m": 0.05}, {"height_m": -0.1}, {"bottom_m": 0.2}, {"mass_kg": 0.0}])
def test_bad_glass_parameters_raise(kwargs):
    with pytest.raises(SimError):
        make_glass(**kwargs)


def test_user_mesh_loads_recentres_and_rests(tmp_path):
    import open3d as o3d

    box = o3d.geometry.TriangleMesh.create_box(40.0, 30.0, 60.0)  # mm
    box.translate((100.0, -20.0, 5.0))
    path = tmp_path / "block.stl"
    box.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(path), box)
    obj = load_mesh_object(path, mass_kg=0.2, scale=0.001)
    assert obj.category == "mesh" and obj.name == "block"
    lo, hi = obj.vertices_m.min(axis=0), obj.vertices_m.max(axis=0)
    np.testing.assert_allclose(lo, [-0.02, -0.015, 0.0], atol=1e-9)
    np.testing.assert_allclose(hi, [0.02, 0.015, 0.06], atol=1e-9)
    assert make_object(str(path), scale=0.001).params["path"] == str(path)
    odd = tmp_path / 'my "mug" & co.stl'
    o3d.io.write_triangle_mesh(str(odd), box)
    odd_obj = load_mesh_object(odd, scale=0.001)
    assert odd_obj.name == "my__mug____co"
    mujoco.MjModel.from_xml_string(world_xml(odd_obj))  # the name is safe inside MJCF
    _, data = settle(world_xml(obj, pos_m=(0, 0, 0.01)))
    assert abs(data.qpos[2]) < 1e-3


@pytest.mark.parametrize("content", [b"", b"this is not a mesh\n", b"v 0 0 0\nv 1 0 0\n"])
def test_unreadable_or_empty_mesh_names_the_file(tmp_path, content):
    path = tmp_path / "broken.obj"
    path.write_bytes(content)
    with pytest.raises(SimError, match="broken.obj"):
        load_mesh_object(path)


def test_missing_or_unsupported_mesh_file(tmp_path):
    with pytest.raises(SimError, match="nope.ply"):
        load_mesh_object(tmp_path / "nope.ply")
    (tmp_path / "model.fbx").write_text("x")
    with pytest.raises(SimError, match="unsupported"):
        load_mesh_object(tmp_path / "model.fbx")


def test_convex_decomposition_keeps_a_user_cup_hollow(tmp_path):
    import open3d as o3d

    cup = make_glass(n_lon=16, wall_m=0.006)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(cup.vertices_m), o3d.utility.Vector3iVector(cup.faces))
    path = tmp_path / "cup.obj"
    o3d.io.write_triangle_mesh(str(path), mesh)
    hull = load_mesh_object(path)
    fast = {"mcts_iterations": 60, "mcts_nodes": 10, "resolution": 1000}
    parts = load_mesh_object(path, collision="decompose", max_pieces=12, coacd_options=fast)
    assert len(hull.collision) == 1 and 2 <= len(parts.collision) <= 12
    ball = '<body name="ball" pos="0 0 0.2"><freejoint/><geom type="sphere" size="0.01" mass="0.01"/></body>'
    for obj, inside in ((hull, False), (parts, True)):
        _, data = settle(world_xml(obj, pos_m=(0, 0, 0), extra_bodies=ball))
        ball_z = data.qpos[7 + 2]
        assert (ball_z < 0.05) == inside  # in the cup, or stuck on the hull's lid
    with pytest.raises(SimError, match="hull, decompose"):
        load_mesh_object(path, collision="vhacd")


def test_open_mesh_uses_its_hull_for_inertia_and_a_flat_mesh_is_rejected(tmp_path):
    import open3d as o3d

    box = o3d.geometry.TriangleMesh.create_box(0.05, 0.05, 0.08)
    tris, v = np.asarray(box.triangles), np.asarray(box.vertices)
    box.triangles = o3d.utility.Vector3iVector(tris[~np.all(np.isclose(v[tris][:, :, 2], 0.08), axis=1)])
    path = tmp_path / "open_box.obj"
    o3d.io.write_triangle_mesh(str(path), box)
    obj = load_mesh_object(path, mass_kg=0.1)
    assert not is_closed(obj.faces)
    com, inertia = obj.mass_properties()  # the solid box's: m (b^2 + c^2) / 12
    np.testing.assert_allclose(com, [0, 0, 0.04], atol=1e-9)
    np.testing.assert_allclose(np.diag(inertia), 0.1 / 12 * np.array([0.05**2 + 0.08**2] * 2 + [2 * 0.05**2]), rtol=1e-6)
    mujoco.MjModel.from_xml_string(world_xml(obj))
    flat = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]),
                                     o3d.utility.Vector3iVector([[0, 1, 2], [1, 3, 2]]))
    flat_path = tmp_path / "sheet.obj"
    o3d.io.write_triangle_mesh(str(flat_path), flat)
    with pytest.raises(SimError, match="sheet.obj.*degenerate"):
        load_mesh_object(flat_path)


def pinch_and_lift(obj, grip_z_m: float, lift_m: float = 0.05) -> np.ndarray:
    """Two capsule fingers squeeze ``obj`` with 8 N each, then lift it; returns the object's qpos."""
    finger = '<geom type="capsule" fromto="0 0 -0.02 0 0 0.02" size="0.008" friction="1 0.005 0.0001" condim="4" mass="0.05"/>'
    xml = f"""<mujoco><option timestep="0.001" cone="elliptic" impratio="10"/>
  <asset>{obj.mjcf_assets()}</asset>
  <worldbody><geom name="floor" type="plane" size="1 1 0.1"/>
    {obj.mjcf_body()}
    <body name="lift" pos="0 0 {grip_z_m}"><joint name="lift_z" type="slide" axis="0 0 1" damping="50"/>
      <geom type="box" size="0.01 0.01 0.01" pos="0 0 0.12" mass="0.2" contype="0" conaffinity="0"/>
      <body pos="-0.05 0 0"><joint name="left_x" type="slide" axis="1 0 0" damping="5"/>{finger}</body>
      <body pos="0.05 0 0"><joint name="right_x" type="slide" axis="-1 0 0" damping="5"/>{finger}</body>
    </body></worldbody>
  <actuator><position joint="lift_z" kp="2000"/><motor joint="left_x"/><motor joint="right_x"/></actuator>
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.ctrl[:] = [0.0, 8.0, 8.0]
    for i in range(3000):
        data.ctrl[0] = float(np.clip((i - 500) / 1000, 0.0, 1.0)) * lift_m
        mujoco.mj_step(model, data)
    assert sum(int(w.number) for w in data.warning) == 0
    return data.qpos[:7].copy()


@pytest.mark.parametrize("factory, grip_z_m", [(make_glass, 0.06), (make_sphere, 0.035)])
def test_object_is_held_by_a_pinch_and_lifted(factory, grip_z_m):
    qpos = pinch_and_lift(factory(), grip_z_m)
    assert qpos[2] > 0.045  # lifted 5 cm, at most 5 mm slip
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, qpos[3:7])
    assert rot[8] > 0.99  # tilted less than 8 degrees


@pytest.mark.parametrize("lying", [False, True])
def test_cylinder_has_its_volume_and_rests_still(lying):
    r, h = 0.02, 0.1
    obj = make_object("cylinder", radius_m=r, height_m=h, lying=lying)
    assert is_closed(obj.faces)
    assert obj.volume_m3() == pytest.approx(np.pi * r * r * h, rel=0.01)  # 32-gon: 0.6 % under the circle
    ext = obj.vertices_m.max(axis=0) - obj.vertices_m.min(axis=0)
    np.testing.assert_allclose(ext, (2 * r, h, 2 * r) if lying else (2 * r, 2 * r, h), atol=1e-9)
    assert obj.vertices_m[:, 2].min() == pytest.approx(0.0, abs=1e-12)  # rests on its bottom
    model, data = settle(world_xml(obj, pos_m=(0.0, 0.0, 0.001)), 1.0)
    assert np.linalg.norm(data.qvel[:6]) < 1e-3  # lying on its side it does not roll away
    assert data.qpos[2] + obj.mass_properties()[0][2] == pytest.approx(r if lying else h / 2, abs=1e-3)


def test_object_on_a_stand_stays_up():
    from sim_backend.objects import on_stand

    ball = on_stand(make_sphere(radius_m=0.012, mass_kg=0.02), height_m=0.06)
    assert ball.params["stand_m"] == 0.06
    assert ball.vertices_m[:, 2].min() == pytest.approx(0.06)
    model, data = settle(world_xml(ball, pos_m=(0.0, 0.0, 0.0005)), 1.5)
    centre_z = data.qpos[2] + ball.mass_properties()[0][2]
    assert centre_z == pytest.approx(0.06 + 0.012, abs=1e-3)  # upright on its base plate
