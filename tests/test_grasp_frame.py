"""The grasp frame: carried through the deformation field and the pose; quaternion helpers."""

import numpy as np
import pytest

from learning.categories import canonical_model, generate_instances
from learning.errors import LearningError
from learning.grasp_frame import GraspFrame, carried_anchor_m, matrix_to_quat, quat_to_matrix
from learning.shape_space import ShapeSpace, ShapeSpaceConfig


@pytest.fixture(scope="module")
def sphere_space():
    objects, clouds = generate_instances("sphere", 5, 0, 0)
    _, canonical = canonical_model("sphere")
    cfg = ShapeSpaceConfig(latent_dim=1, max_iterations=60, canonical_points=300, training_points=600)
    return objects, ShapeSpace(cfg).fit(canonical, clouds)


def test_quaternions_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        q *= np.sign(q[0])
        R = quat_to_matrix(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(matrix_to_quat(R), q, atol=1e-9)


def test_the_anchor_follows_the_top_of_each_training_sphere(sphere_space):
    objects, space = sphere_space
    for obj, x in zip(objects, space.latents_):
        top = obj.vertices_m[:, 2].max()  # the sphere's top point (its diameter)
        a = carried_anchor_m(space, x)
        assert abs(a[2] - top) < 0.15 * top, (a, top)
    tops = [o.vertices_m[:, 2].max() for o in objects]
    carried = [carried_anchor_m(space, x)[2] for x in space.latents_]
    assert np.corrcoef(tops, carried)[0, 1] > 0.95  # it adapts to the size, not a constant


def test_wrist_pose_is_carried_by_a_planted_pose(sphere_space, tmp_path):
    _, space = sphere_space
    wrist_local = np.array([[-0.12, 0.0, 0.15]] * len(space.latents_))
    frame = GraspFrame.from_demonstrations(space, space.latents_, wrist_local, (0.5, -0.5, 0.5, -0.5))
    x = space.latents_[2]
    p0, q0 = frame.wrist_pose(space, x)
    yaw = 0.7
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    t = np.array([0.1, -0.05, 0.0])
    p1, q1 = frame.wrist_pose(space, x, R, t)
    np.testing.assert_allclose(p1, R @ p0 + t, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q1), R @ quat_to_matrix(q0), atol=1e-12)
    again = GraspFrame.load(frame.save(tmp_path / "f.json"))
    np.testing.assert_allclose(again.wrist_pose(space, x)[0], p0)
    with pytest.raises(LearningError, match="one latent per"):
        GraspFrame.from_demonstrations(space, space.latents_, wrist_local[:2], (1, 0, 0, 0))


def test_the_anchor_is_the_one_the_demonstrated_wrists_keep_steady(sphere_space):
    """Wrists demonstrated 3 cm above each sphere's top give the top anchor and follow the top;
    wrists at one height above the table (fingertips reaching down) give the bottom anchor and
    stay at that height whatever the size."""
    objects, space = sphere_space
    tops = np.array([o.vertices_m[:, 2].max() for o in objects])
    on_top = np.column_stack([np.full(len(tops), -0.12), np.zeros(len(tops)), tops + 0.03])
    fixed = np.column_stack([np.full(len(tops), -0.12), np.zeros(len(tops)), np.full(len(tops), 0.09)])
    top_frame = GraspFrame.from_demonstrations(space, space.latents_, on_top, (0.5, -0.5, 0.5, -0.5))
    table_frame = GraspFrame.from_demonstrations(space, space.latents_, fixed, (0.5, -0.5, 0.5, -0.5))
    heights_top = [top_frame.wrist_pose(space, x)[0][2] for x in space.latents_]
    heights_fixed = [table_frame.wrist_pose(space, x)[0][2] for x in space.latents_]
    np.testing.assert_allclose(heights_top, tops + 0.03 + 0.02, atol=0.006)  # standoff 0.02 above the grasp
    np.testing.assert_allclose(heights_fixed, 0.09 + 0.02, atol=0.006)
    assert np.ptp(heights_top) > 0.01  # the sizes differ: a constant would fail the first check


def test_an_offset_that_changes_with_the_size_is_learned_and_predicts_a_left_out_demonstration(sphere_space):
    """The operator holds the fingertips' palm 0.33 mm higher per mm of lower ball top (as
    ``exograsp.experiment.demos`` does): fitted on four demonstrations, the frame puts the
    fifth ball's wrist where the rule puts it (the constant offset of the mean misses it by
    millimetres); a steady height stays steady."""
    objects, space = sphere_space
    tops = np.array([o.vertices_m[:, 2].max() for o in objects])
    rule = 0.09 - 0.33 * (tops - 0.06)
    wrists = np.column_stack([np.full(len(tops), -0.12), np.zeros(len(tops)), rule])
    constant_miss = []
    for out in range(len(tops)):
        keep = np.arange(len(tops)) != out
        frame = GraspFrame.from_demonstrations(space, space.latents_[keep], wrists[keep], (0.5, -0.5, 0.5, -0.5))
        assert frame.offset_per_latent_m  # affine in the latent
        z = frame.wrist_pose(space, space.latents_[out])[0][2] - frame.standoff_m
        assert abs(z - rule[out]) < 0.0015, (out, z, rule[out])
        constant_miss.append(abs(wrists[keep, 2].mean() - rule[out]))  # what a constant offset would predict
    assert max(constant_miss) > 0.003, constant_miss
    fixed = np.column_stack([np.full(len(tops), -0.12), np.zeros(len(tops)), np.full(len(tops), 0.09)])
    steady = GraspFrame.from_demonstrations(space, space.latents_, fixed, (1, 0, 0, 0))
    np.testing.assert_allclose([steady.wrist_pose(space, x)[0][2] for x in space.latents_], 0.11, atol=1e-3)
