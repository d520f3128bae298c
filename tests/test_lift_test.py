"""The MuJoCo lift test: a firm grasp holds, an open hand misses, a wrist inside the object collides."""

import numpy as np
import pytest

from sim_backend import cli as sim_cli
from sim_backend.errors import SimError
from sim_backend.lift_test import LiftConfig, lift_trial, squeeze_rad
from sim_backend.objects import make_mug, make_sphere
from sim_backend.scene import palm_down_quat_wxyz

QUICK = LiftConfig(hold_s=1.0)


def _pregrasp(obj, offset=(-0.01, 0.0, 0.02)):
    return sim_cli.grasp_wrist_pos_m(obj, 0.4, offset) + [0.0, 0.0, 0.02]


def test_a_closed_hand_lifts_and_holds_the_sphere_and_an_open_one_misses():
    obj = make_sphere(0.04, 0.12)
    held = lift_trial(obj, (0.0, 0.0, 0.4), 0.3, _pregrasp(obj), palm_down_quat_wxyz(), sim_cli.GRASP_TARGET_RAD,
                      LiftConfig(hold_s=1.0, margin=True))
    assert held.success and held.failure == "" and held.lift_m > 0.04
    assert held.move_in_m > 0.0 and np.isfinite(held.margin_n) and held.margin_n > 0.5
    assert held.n_warnings == 0
    missed = lift_trial(obj, (0.0, 0.0, 0.4), 0.3, _pregrasp(obj), palm_down_quat_wxyz(), np.zeros(9), QUICK)
    assert not missed.success and missed.failure == "missed" and abs(missed.lift_m) < 0.01


def test_a_pregrasp_inside_the_object_is_a_collision_and_bad_targets_are_refused():
    obj = make_sphere(0.04, 0.12)
    low = _pregrasp(obj) - [0.0, 0.0, 0.06]
    r = lift_trial(obj, (0.0, 0.0, 0.4), 0.0, low, palm_down_quat_wxyz(), sim_cli.GRASP_TARGET_RAD, QUICK)
    assert not r.success and r.failure == "collided" and r.sim_s < 1.0
    with pytest.raises(SimError, match="9 finite"):
        lift_trial(obj, (0.0, 0.0, 0.4), 0.0, low, palm_down_quat_wxyz(), np.zeros(8), QUICK)


def test_the_mug_is_lifted_at_its_body_whatever_the_handle_direction():
    obj = make_mug()
    assert len(obj.collision) == 17 + 6  # 16 wall pieces + bottom, 6 handle pieces
    w = _pregrasp(obj, (0.0, 0.0, 0.0))
    r = lift_trial(obj, (0.02, -0.01, 0.4), 1.2, w + [0.02, -0.01, 0.0], palm_down_quat_wxyz(),
                   0.7 * sim_cli.GRASP_TARGET_RAD, QUICK)
    assert r.success, r


def test_the_close_squeezes_the_flexion_channels_and_the_thumb_opposition_but_not_the_spread():
    add = squeeze_rad(LiftConfig(squeeze_rad=0.3, opposition_squeeze_rad=0.15))
    assert add.shape == (9,)
    assert np.allclose(add[[0, 2, 3, 4, 5, 6, 7]], 0.3) and add[1] == 0.15 and add[8] == 0.0
    assert np.all(squeeze_rad(LiftConfig(squeeze_rad=0.0, opposition_squeeze_rad=0.0)) == 0.0)
