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
    return GraspModel("sphere", space, synergies, learner, frame), objects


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
    assert plan.wrist_pos_m[2] == pytest.approx(top + 0.03 + m.frame.standoff_m, abs=0.012)
    assert np.linalg.norm(plan.t[:2] - [0.03, -0.02]) < 0.01  # the sphere is where it stands
    assert plan.summary()["channel_names"] == list(svh.CHANNEL_NAMES)


def test_nearest_and_mean_grasps_and_save_load(model, tmp_path):
    m, objects = model
    np.testing.assert_allclose(m.mean_synergies(), m.learner.S_train_.mean(axis=0))
    i = 2
    np.testing.assert_allclose(m.nearest_synergies(m.learner.X_train_[i] + 1e-6), m.learner.S_train_[i])
    again = GraspModel.load(m.save(tmp_path / "sphere"))
    cloud = observe(objects[1], DepthCamera(), (0.0, 0.0), 0.0, random_state=5)
    a, b = m.infer(cloud, table_z_m=0.0), again.infer(cloud, table_z_m=0.0)
    np.testing.assert_allclose(a.q_rad, b.q_rad, atol=1e-9)
    np.testing.assert_allclose(a.wrist_pos_m, b.wrist_pos_m, atol=1e-9)
    (tmp_path / "sphere" / "grasp_learner.npz").unlink()
    with pytest.raises(LearningError, match="grasp_learner.npz"):
        GraspModel.load(tmp_path / "sphere")
