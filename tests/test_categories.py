"""Categories: the paper's training sets, canonical models, novel test sets, users' folders."""

import mujoco
import numpy as np
import open3d as o3d
import pytest

from learning.categories import (
    canonical_model,
    generate_instances,
    glass_test_set,
    glass_training_set,
    load_category_folder,
    sphere_test_set,
    sphere_training_set,
)
from learning.errors import LearningError, PointCloudError
from learning.point_clouds import ModelCloudConfig
from sim_backend.mesh_geometry import is_closed
from sim_backend.objects import make_glass

COARSE = ModelCloudConfig(voxel_m=0.008, resolution_px=64)


@pytest.fixture(scope="module")
def glasses():
    return glass_training_set(random_state=0, cloud_config=COARSE)


def test_glass_training_set_is_16_valid_glasses(glasses):
    objects, clouds = glasses
    assert len(objects) == len(clouds) == 16
    heights = [o.params["height_m"] for o in objects]
    diameters = [max(o.params["top_diameter_m"], o.params["bottom_diameter_m"]) for o in objects]
    assert all(0.07 <= h <= 0.18 for h in heights) and all(0.045 <= d <= 0.10 for d in diameters)
    assert np.std(heights) > 0.005 and np.std(diameters) > 0.003  # a real spread, not copies
    for obj, cloud in zip(objects, clouds):
        assert obj.category == "glass" and is_closed(obj.faces)
        assert cloud.ndim == 2 and cloud.shape[1] == 3 and len(cloud) > 100
        np.testing.assert_allclose(np.ptp(cloud[:, 2]), obj.params["height_m"], atol=0.01)
    assert len({o.name for o in objects}) == 16


def test_generated_glass_matches_a_procedural_glass(glasses):
    """The mesh of a generated glass is (outside) the frustum its measured parameters describe."""
    obj = glasses[0][3]
    p = obj.params
    ref = make_glass(p["height_m"], p["top_diameter_m"], p["bottom_diameter_m"], p["wall_m"], bottom_m=p["bottom_m"])
    assert obj.volume_m3() == pytest.approx(ref.volume_m3(), rel=0.05)


def test_generated_glasses_compile_and_stand(glasses):
    obj = glasses[0][5]
    xml = (f'<mujoco><asset>{obj.mjcf_assets()}</asset><worldbody><geom type="plane" size="1 1 .1"/>'
           f"{obj.mjcf_body(pos_m=(0, 0, 0.01))}</worldbody></mujoco>")
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for _ in range(1000):
        mujoco.mj_step(model, data)
    assert sum(int(w.number) for w in data.warning) == 0
    assert abs(data.qpos[2]) < 1e-3 and np.linalg.norm(data.qvel) < 1e-3


def test_sphere_training_set_varies_only_by_global_scale():
    objects, clouds = sphere_training_set(random_state=0, cloud_config=COARSE)
    assert len(objects) == 9
    for obj, cloud in zip(objects, clouds):
        r = obj.params["radius_m"]
        assert 0.02 <= r <= 0.06
        dist = np.linalg.norm(cloud - np.array([0, 0, r]), axis=1)
        np.testing.assert_allclose(dist, r, atol=0.008)


def test_canonical_model_is_the_mean_instance():
    obj, cloud = canonical_model("glass", COARSE)
    assert obj.params["height_m"] == pytest.approx(0.12)
    assert obj.params["top_diameter_m"] == pytest.approx(0.075)
    assert obj.params["bottom_diameter_m"] == pytest.approx(0.06)
    np.testing.assert_allclose(obj.vertices_m, make_glass().vertices_m, atol=1e-12)
    with pytest.raises(LearningError, match="sphere, glass, mug"):
        canonical_model("teapot")


def test_sets_are_deterministic_and_test_instances_novel(glasses):
    again, _ = glass_training_set(n=3, random_state=0, cloud_config=COARSE)
    for a, b in zip(glasses[0][:3], again):
        np.testing.assert_array_equal(a.vertices_m, b.vertices_m)
    test, test_clouds = glass_test_set(n=4, random_state=0, cloud_config=COARSE)
    train_dims = {(round(o.params["height_m"], 6), round(o.params["top_diameter_m"], 6)) for o in glasses[0]}
    assert all((round(o.params["height_m"], 6), round(o.params["top_diameter_m"], 6)) not in train_dims for o in test)
    assert len(test_clouds) == 4 and len(sphere_test_set(n=2, cloud_config=COARSE)[0]) == 2


def _write_cloud(path, points):
    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)))


def test_load_category_folder_reads_clouds_and_ray_casts_meshes(tmp_path, rng):
    pts = rng.normal(size=(200, 3)) * [0.03, 0.03, 0.05]
    _write_cloud(tmp_path / "a_cloud.pcd", pts)
    _write_cloud(tmp_path / "b_cloud.ply", pts + 1.0)
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=0.04, resolution=20)
    o3d.io.write_triangle_mesh(str(tmp_path / "c_ball.ply"), mesh)
    o3d.io.write_triangle_mesh(str(tmp_path / "d_ball.obj"), mesh)
    (tmp_path / "notes.txt").write_text("ignored")
    names, clouds = load_category_folder(tmp_path, COARSE)
    assert names == ["a_cloud", "b_cloud", "c_ball", "d_ball"]
    np.testing.assert_allclose(clouds[0], pts, atol=1e-6)  # clouds read as they are
    np.testing.assert_allclose(clouds[1], pts + 1.0, atol=1e-6)
    for ray_cast in clouds[2:]:  # meshes ray-cast, moved to their bottom centre
        dist = np.linalg.norm(ray_cast - np.array([0, 0, 0.04]), axis=1)
        assert np.all(np.abs(dist - 0.04) < 0.008) and len(ray_cast) > 50


@pytest.mark.parametrize("name, points, match", [
    ("few.pcd", np.random.default_rng(0).normal(size=(5, 3)), "at least 10"),
    ("line.pcd", np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0]), "collinear"),
    ("plane.pcd", np.column_stack([np.random.default_rng(1).normal(size=(50, 2)), np.zeros(50)]), "coplanar"),
])
def test_degenerate_clouds_are_rejected_by_name(tmp_path, name, points, match):
    _write_cloud(tmp_path / name, points)
    with pytest.raises(PointCloudError, match=f"{name}.*{match}"):
        load_category_folder(tmp_path)


def test_unreadable_empty_and_missing(tmp_path):
    with pytest.raises(PointCloudError, match="does not exist"):
        load_category_folder(tmp_path / "nowhere")
    with pytest.raises(PointCloudError, match="no model files"):
        load_category_folder(tmp_path)
    (tmp_path / "junk.pcd").write_text("not a point cloud\n")
    with pytest.raises(PointCloudError, match="junk.pcd"):
        load_category_folder(tmp_path)
    (tmp_path / "junk.pcd").unlink()
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(PointCloudError, match="empty.obj"):
        load_category_folder(tmp_path)


def test_a_stratified_training_set_spans_the_category_and_streams_stay_apart():
    """9 stratified spheres: one radius per ninth of the size distribution (radius = 0.04 m ×
    scale, scale ~ N(1, 0.2²)), so the smallest is below the 1/9 quantile and the largest above
    8/9; the validation stream is neither the training nor the test stream."""
    from scipy.stats import norm

    objs, _ = generate_instances("sphere", 9, 0, 0, design="stratified")
    r = np.sort([o.params["radius_m"] for o in objs])
    q = np.floor(norm.cdf((r / 0.04 - 1.0) / 0.2) * 9).astype(int)
    assert sorted(q) == list(range(9))
    assert r[0] < 0.04 * (1 + 0.2 * norm.ppf(1 / 9)) < 0.04 * (1 + 0.2 * norm.ppf(8 / 9)) < r[-1]
    val, _ = generate_instances("sphere", 3, 0, 2)
    test, _ = generate_instances("sphere", 3, 0, 1)
    assert [o.name for o in val] == ["sphere_val_00", "sphere_val_01", "sphere_val_02"]
    radii = {round(o.params["radius_m"], 9) for o in objs} | {round(o.params["radius_m"], 9) for o in test}
    assert not radii & {round(o.params["radius_m"], 9) for o in val}
    with pytest.raises(PointCloudError, match="design"):
        generate_instances("sphere", 3, 0, 0, design="grid")


def test_a_wider_spread_stratifies_a_1_5x_wider_gaussian():
    """spread 1.5: each of 12 spheres in its own twelfth of N(1, (1.5 · 0.2)²) (draws outside the
    category's 4-12 cm diameters redrawn in the same stratum), reaching smaller balls than
    spread 1; a spread ≤ 0 is refused."""
    from scipy.stats import norm

    wide, _ = generate_instances("sphere", 12, 0, 0, design="stratified", spread=1.5)
    narrow, _ = generate_instances("sphere", 12, 0, 0, design="stratified")
    r = np.sort([o.params["radius_m"] for o in wide])
    q = np.floor(norm.cdf((r / 0.04 - 1.0) / 0.3) * 12).astype(int)
    assert sorted(q) == list(range(12))
    assert r[0] < min(o.params["radius_m"] for o in narrow) and 0.02 <= r[0] < 0.04 * (1 + 0.3 * norm.ppf(1 / 12))
    assert r[-1] <= 0.06
    with pytest.raises(PointCloudError, match="spread"):
        generate_instances("sphere", 3, 0, 0, design="stratified", spread=0.0)
