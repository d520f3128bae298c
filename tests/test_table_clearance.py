"""The open hand's distance to the table (MuJoCo), and the operator's grasp-type choice by it."""

from dataclasses import replace

import numpy as np
import pytest

from exograsp.experiment.demos import GRASP_TYPES, choose_grasp_type
from sim_backend import cli as sim_cli
from sim_backend.objects import make_glass, make_sphere
from sim_backend.scene import SceneConfig, palm_down_quat_wxyz
from sim_backend.table_clearance import open_hand_table_distance_m

TABLE_Z = SceneConfig().table_top_z_m


def test_the_distance_follows_the_wrist_and_the_thumb_is_the_lowest_part():
    quat = palm_down_quat_wxyz()
    high = open_hand_table_distance_m([0.0, 0.0, TABLE_Z + 0.20], quat, TABLE_Z)
    low = open_hand_table_distance_m([0.0, 0.0, TABLE_Z + 0.05], quat, TABLE_Z)
    assert high - low == pytest.approx(0.15, abs=1e-4)  # a rigid hand moved 15 cm down
    assert 0.06 < 0.20 - high < 0.11  # the open thumb hangs 6-11 cm below the wrist
    assert low < 0  # 5 cm above the table the open hand is in it
    flexed = open_hand_table_distance_m([0.0, 0.0, TABLE_Z + 0.20], quat, TABLE_Z, q_rad=[0.9] + [0.0] * 8)
    assert flexed > high + 0.02  # flexing the thumb lifts the lowest point


def test_the_operator_takes_small_balls_with_the_fingertips_and_the_rest_with_the_palm():
    small, large = make_sphere(0.022, 0.03), make_sphere(0.040, 0.12)
    assert choose_grasp_type(small, "sphere").name == "precision"
    assert choose_grasp_type(large, "sphere").name == "power"
    assert choose_grasp_type(make_glass(), "glass").name == "wrap"  # one type: no choice
    precision = GRASP_TYPES["sphere"][1]
    # the fingertip grasp holds the palm face 7.2 cm above the table over a 3 cm ball, 0.33 mm higher per mm of lower top
    for r, palm_m in ((0.030, 0.072), (0.0225, 0.072 + 0.33 * 0.015), (0.020, 0.072 + 0.33 * 0.020)):
        ball = replace(make_sphere(r, 0.05), name="b")
        wrist = sim_cli.grasp_wrist_pos_m(ball, TABLE_Z, precision.offset_for(ball))
        assert wrist[2] - sim_cli.PALM_FACE_Y_M - TABLE_Z == pytest.approx(palm_m, abs=1e-4)
    power = GRASP_TYPES["sphere"][0]
    assert power.offset_for(large) == power.offset_hand_m
    assert np.isclose(precision.offset_for(small)[1] - precision.offset_for(large)[1], 2 * (0.040 - 0.022) * (1 + 0.33))
