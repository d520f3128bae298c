"""The SVH emulator's MuJoCo plant: kinematic while homing, the MuJoCo hand afterwards, so
the serial driver's fingers stop on a simulated object with their currents at the limits."""

import numpy as np
import pytest

from exograsp.sim_scenario import WristApproach
from exograsp.spec import ObjectSpec
from hardware.clock import SimClock
from hardware.svh_serial import protocol as p
from hardware.svh_serial import random_stops
from hardware.svh_serial.homing import DEFAULT_HOME, TickMap
from sim_backend.sim_hand import SimHand
from sim_backend.svh_emulator_plant import SimHandPlant

pytestmark = pytest.mark.timeout(120)


def _plant():
    lo, hi = random_stops(np.random.default_rng(3))
    clock = SimClock(10.0)
    approach = WristApproach.for_object(ObjectSpec(name="glass"), clock, 0.5, start_s=0.0)
    hand = SimHand(approach.hand_config(), obj=approach.obj)
    hand.connect()
    hand.home()
    approach.driver = hand
    plant = SimHandPlant(hand, lo, hi, on_step=approach, speed_gain_per_s=50.0)
    stops = np.where([h.direction > 0 for h in DEFAULT_HOME], hi, lo)
    return plant, TickMap(DEFAULT_HOME, stops), approach


def test_while_homing_the_plant_is_kinematic_and_the_wrist_waits():
    plant, tm, approach = _plant()
    par = p.parameters_for_firmware(2, 3)
    one = np.zeros(9, bool)
    one[3] = True
    target = np.full(9, -10**6)  # channel 3 homes toward its lower stop
    for _ in range(300):
        plant.step(1e-3, target, one, par.position, par.current)
    assert not approach.done and approach.start_s == 0.0  # the approach waits for homing
    np.testing.assert_array_equal(plant.position_ticks, plant.kin.position_ticks)
    assert plant.position_ticks[3] == plant.kin.stop_lo[3]  # at its hard stop
    assert plant.current_ma[3] <= 0.75 * par.current[3].wmn  # pushing against it: a homing hit
    assert np.all(plant.current_ma[~one] == 0.0)


def test_after_homing_fingers_stop_on_the_glass_with_their_currents_at_the_limits():
    plant, tm, approach = _plant()
    par = p.parameters_for_firmware(2, 3)
    target_rad = np.array([0.9, 0.9, 1.2, 0.78, 1.2, 0.78, 0.95, 0.95, 0.3])
    for _ in range(1500):
        plant.step(1e-3, tm.to_ticks(target_rad), np.ones(9, bool), par.position, par.current)
    assert approach.done  # the wrist reached its grasp pose around the glass
    q = tm.to_rad(plant.position_ticks)
    limit = np.array([c.wmx for c in par.current])
    blocked = q < target_rad - 0.1
    assert blocked.sum() >= 3, q  # the glass is in the way of several fingers
    np.testing.assert_allclose(np.abs(plant.current_ma[blocked]), limit[blocked], rtol=0.02)
    free = np.abs(q - target_rad) < 0.02
    assert free.any() and np.all(np.abs(plant.current_ma[free]) < limit[free])
    np.testing.assert_allclose(q, plant.hand.read().channel_position_rad, atol=2 * np.abs(tm.ticks2rad).max())
