"""GraspModel: view -> registration -> GPs -> IK hook -> targets and wrist pose; save/load."""

import numpy as np
import pytest

from exograsp.experiment.train import observe
from hardware import svh
from learning.categories import canonical_model, generate_instances
from learning.errors import LearningError
from learning.grasp_frame import GraspFrame
from learning.grasp_inference import GraspModel
from learning.grasp_learner import GraspLearner
from learning.grasp_types import GraspType, TypeSelector
from learning.shape_space import ShapeSpace, ShapeSpaceConfig
from learning.synergies import SynergySpace
from sim_backend.depth_camera import DepthCamera


@pytest.fixture(scope="module")
def model():
    objects, clouds = generate_instances("sphere", 6, 1, 0)
    _, canonical = canonical_model("sphere")
    cfg = ShapeSpaceConfig(latent_dim=1, max_iterations=40, canonical_points=300, training_points=400)
    space = ShapeSpace(cfg).fit(canonical, clouds)
    rng = np.random.default_rng(0)
    Q = np.clip(0.4 + 0.2 * rng.standard_normal((20, 9)), svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)
    synergies = SynergySpace(2).fit(Q)
    # planted relation: the first synergy grows with the latent (the sphere's size), the second is constant
    X = space.latents_
    S = np.column_stack([3.0 * X[:, 0], np.full(len(X), 0.1)])
    learner = GraspLearner(random_state=0).fit(X, S)
    wrist = np.stack([[-0.12, 0.0, o.vertices_m[:, 2].max() + 0.03] for o in objects])
    frame = GraspFrame.from_demonstrations(space, X, wrist, (0.5, -0.5, 0.5, -0.5))
    return GraspModel("sphere", space, synergies, (GraspType("power", learner, frame),)), objects


def test_a_view_gives_the_planted_grasp_and_a_wrist_above_the_object(model):
    m, objects = model
    obj = objects[4]
    cloud = observe(obj, DepthCamera(), (0.03, -0.02), 0.5, random_state=3)
    calls = []

    def ik(space, s):
        calls.append(s.copy())
        return s + np.array([0.0, 0.05]), {"ik": "test", "corrected": True}

    plan = m.infer(cloud, table_z_m=0.0, ik=ik)
    assert set(plan.timings_s) == {"registration", "gp", "ik", "total"}
    assert plan.s[0] == pytest.approx(3.0 * plan.x[0], abs=0.05 + 0.1 * abs(plan.x[0]))
    assert len(calls) == 1 and plan.s_final[1] == pytest.approx(plan.s[1] + 0.05)
    np.testing.assert_allclose(plan.q_rad, m.channel_targets(plan.s_final))
    assert plan.ik_info["corrected"] is True
    top = obj.vertices_m[:, 2].max()
    assert plan.wrist_pos_m[2] == pytest.approx(top + 0.03 + m.types[0].frame.standoff_m, abs=0.012)
    assert plan.grasp_type == "power" and plan.press
    assert np.linalg.norm(plan.t[:2] - [0.03, -0.02]) < 0.01  # the sphere is where it stands
    assert plan.summary()["channel_names"] == list(svh.CHANNEL_NAMES)


def test_nearest_and_mean_grasps_and_save_load(model, tmp_path):
    m, objects = model
    learner = m.types[0].learner
    np.testing.assert_allclose(m.mean_synergies(), learner.S_train_.mean(axis=0))
    i = 2
    np.testing.assert_allclose(m.nearest_synergies(learner.X_train_[i] + 1e-6), learner.S_train_[i])
    again = GraspModel.load(m.save(tmp_path / "sphere"))
    cloud = observe(objects[1], DepthCamera(), (0.0, 0.0), 0.0, random_state=5)
    a, b = m.infer(cloud, table_z_m=0.0), again.infer(cloud, table_z_m=0.0)
    np.testing.assert_allclose(a.q_rad, b.q_rad, atol=1e-9)
    np.testing.assert_allclose(a.wrist_pos_m, b.wrist_pos_m, atol=1e-9)
    (tmp_path / "sphere" / "types" / "power" / "grasp_learner.npz").unlink()
    with pytest.raises(LearningError, match="grasp_learner.npz"):
        GraspModel.load(tmp_path / "sphere")


def test_a_model_of_the_first_format_loads_as_one_grasp_type(model, tmp_path):
    """A folder written before grasp types (one learner and frame at its top) still loads."""
    import json

    m, objects = model
    folder = m.save(tmp_path / "new")
    old = tmp_path / "old"
    old.mkdir()
    for name in ("shape_space.npz", "synergies.npz"):
        (old / name).write_bytes((folder / name).read_bytes())
    for name in ("grasp_learner.npz", "grasp_frame.json"):
        (old / name).write_bytes((folder / "types" / "power" / name).read_bytes())
    meta = json.loads((folder / "model.json").read_text())
    meta.pop("types")
    (old / "model.json").write_text(json.dumps(dict(meta, format="exograsp.grasp_model/1")))
    legacy = GraspModel.load(old)
    assert [t.name for t in legacy.types] == ["grasp"] and legacy.selector is None
    cloud = observe(objects[2], DepthCamera(), (0.0, 0.0), 0.0, random_state=6)
    np.testing.assert_allclose(legacy.infer(cloud, table_z_m=0.0).q_rad, m.infer(cloud, table_z_m=0.0).q_rad,
                               atol=1e-9)


def test_two_grasp_types_each_view_gets_the_type_of_its_size(model, tmp_path):
    """Planted: latents below the median were demonstrated one way ("precision": other
    synergies, the wrist 4 cm higher, no press), the rest the other; each view is given
    the type, synergies and wrist of its side, and the model round-trips through its folder."""
    m, objects = model
    space, synergies = m.shape_space, m.synergy_space
    X = space.latents_
    small = X[:, 0] < np.median(X[:, 0])
    wrist = np.stack([[-0.12, 0.0, o.vertices_m[:, 2].max() + (0.07 if sm else 0.03)]
                      for o, sm in zip(objects, small)])
    kinds = []
    for name, rows, s1 in (("power", ~small, 0.1), ("precision", small, -0.4)):
        S = np.column_stack([3.0 * X[rows, 0], np.full(rows.sum(), s1)])
        frame = GraspFrame.from_demonstrations(space, X[rows], wrist[rows], (0.5, -0.5, 0.5, -0.5))
        kinds.append(GraspType(name, GraspLearner(random_state=0).fit(X[rows], S), frame, press=name == "power"))
    selector = TypeSelector().fit(X, np.where(small, "precision", "power"))
    two = GraspModel("sphere", space, synergies, tuple(kinds), selector=selector)
    again = GraspModel.load(two.save(tmp_path / "two"))
    assert [t.name for t in again.types] == ["power", "precision"] and [t.press for t in again.types] == [True, False]
    radii = [o.params["radius_m"] for o in objects]
    for i in (int(np.argmin(radii)), int(np.argmax(radii))):
        cloud = observe(objects[i], DepthCamera(), (0.0, 0.0), 0.0, random_state=7 + i)
        plan, plan_again = two.infer(cloud, table_z_m=0.0), again.infer(cloud, table_z_m=0.0)
        want = "precision" if small[i] else "power"
        assert plan.grasp_type == want and plan.press == (want == "power")
        assert plan.s[1] == pytest.approx(-0.4 if small[i] else 0.1, abs=0.05)
        top = objects[i].vertices_m[:, 2].max()
        assert plan.wrist_pos_m[2] == pytest.approx(top + (0.07 if small[i] else 0.03) + 0.02, abs=0.012)
        np.testing.assert_allclose(plan_again.q_rad, plan.q_rad, atol=1e-9)
        assert plan_again.grasp_type == want
    np.testing.assert_allclose(two.mean_synergies("precision"), kinds[1].learner.S_train_.mean(axis=0))
    with pytest.raises(LearningError, match="no grasp type 'pinch'"):
        two.grasp_type("pinch")
    with pytest.raises(LearningError, match="TypeSelector"):
        GraspModel("sphere", space, synergies, tuple(kinds))
