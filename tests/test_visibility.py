"""Free space of one view and the yaw search it drives (``learning.visibility``), on a mug seen by
the virtual depth camera: a hidden handle is put behind the body, a visible one where it is seen."""

import numpy as np
import pytest

from exograsp.experiment.train import inference_config, observe
from learning.visibility import FreeSpace, FreeSpaceConfig, best_yaw, yaw_matrix
from sim_backend.depth_camera import DepthCamera
from sim_backend.objects import make_mug


@pytest.fixture(scope="module")
def mug_scene():
    camera = DepthCamera()
    mug = make_mug()
    return camera, mug, _surface_points(mug, 2000)


def _surface_points(obj, n: int) -> np.ndarray:
    """``n`` points on the mesh's triangles, area-weighted (the model's full surface, inside too)."""
    rng = np.random.default_rng(0)
    tri = obj.vertices_m[obj.faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    k = rng.choice(len(tri), n, p=area / area.sum())
    a, b = rng.random((2, n, 1))
    flip = (a + b) > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    return tri[k, 0] + a * (tri[k, 1] - tri[k, 0]) + b * (tri[k, 2] - tri[k, 0])


def _view(camera, mug, yaw, xy=(0.01, -0.02)):
    return observe(mug, camera, xy, yaw, random_state=3), np.array([xy[0], xy[1], 0.0])


def _yaw_error_deg(a, b):
    return abs(np.degrees((a - b + np.pi) % (2 * np.pi) - np.pi))


def test_a_handle_put_in_view_is_in_free_space_the_true_pose_is_not(mug_scene):
    camera, mug, local = mug_scene
    yaw = -np.pi / 2  # handle (on the mug's -x side) pointing away from the camera at -y: hidden
    cloud, t = _view(camera, mug, yaw)
    free = FreeSpace(cloud, camera.config.eye_m, table_z_m=0.0)
    true = local @ yaw_matrix(yaw).T + t
    towards = local @ yaw_matrix(np.pi / 2).T + t  # the handle turned to face the camera
    handle = local[:, 0] < -0.04 - 1e-3  # the handle's points (the body's radius is 0.04 m)
    assert handle.sum() > 20
    assert free.in_free_space(true).mean() < 0.03
    assert free.in_free_space(towards)[handle].mean() > 0.5  # the camera would have seen it
    assert free.score(towards) > free.score(true) + 0.05
    # the same rays with no depth test: the view's data term cannot tell the two apart
    no_free = FreeSpace(cloud, camera.config.eye_m, 0.0, FreeSpaceConfig(weight=0.0))
    assert abs(no_free.score(towards) - no_free.score(true)) < 0.02


@pytest.mark.parametrize("yaw", [-np.pi / 2, -1.9, 2.2, 0.6])
def test_best_yaw_turns_a_wrong_start_to_the_handle_seen_or_hidden(mug_scene, yaw):
    camera, mug, local = mug_scene
    cloud, t = _view(camera, mug, yaw)
    free = FreeSpace(cloud, camera.config.eye_m, table_z_m=0.0)
    start = yaw + np.pi * 0.6  # a wrong start, as the upright start of the registration gives
    phi, scores = best_yaw(free, local, yaw_matrix(start), t)
    assert scores.shape == (FreeSpaceConfig().n_yaw,)
    assert _yaw_error_deg(start + phi, yaw) < 30.0


def test_mugs_register_with_the_camera_spheres_and_glasses_as_before():
    camera = DepthCamera()
    mug = inference_config("mug", camera)
    assert mug.yaw_search and np.allclose(mug.camera_eye_m, camera.config.eye_m)
    assert not inference_config("glass", camera).yaw_search and inference_config("sphere", camera).camera_eye_m is None
