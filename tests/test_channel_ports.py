"""The two-port's node side (``teleop.nodes.channel_ports``): finger grouping, the emulated
link, the hand's position-type PC with held-force booking, and the energy exchange on a bus."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from hardware import svh, uhex
from hardware.clock import SimClock
from teleop.bus import LocalBus, codec, topics
from teleop.calibration import Calibration
from teleop.errors import TeleopConfigError
from teleop.mapping import JointMapping, MappingConfig
from teleop.nodes.channel_ports import CHANNEL_FINGER, ExoChannelPort, HandChannelPort, LinkEmulator, power_scale
from teleop.nodes.node import JointStatePublisher
from teleop.passivity_twoport import MasterPort, SlavePort


def test_each_channel_counts_with_the_finger_its_mapping_jacobian_drives():
    jac = JointMapping(Calibration.nominal(), MappingConfig()).jacobian()
    weight = np.array([[np.abs(jac[c, uhex.FINGER_SLICES[f]]).sum() for f in uhex.FINGERS]
                       for c in range(svh.N_CHANNELS)])
    assert tuple(int(i) for i in weight.argmax(axis=1)) == CHANNEL_FINGER


def test_the_link_delays_every_packet_and_drops_the_given_fraction():
    link = LinkEmulator(delay_s=0.02, loss=0.25, seed=3)
    arrivals = []
    for k in range(4000):
        now = k * 1e-3
        link.send(now, now)
        arrivals += [(now, sent) for sent in link.arrived(now)]
    lag = np.array([a - s for a, s in arrivals])
    assert np.allclose(lag, 0.02, atol=1e-9)
    assert 0.22 < link.lost / link.sent < 0.28
    assert len(arrivals) + link.lost + link.in_flight == 4000 and 0 < link.in_flight <= 20  # the last 20 ms
    with pytest.raises(TeleopConfigError):
        LinkEmulator(loss=1.0)


def test_a_finger_is_shortened_as_one_port_and_held_force_books_exactly():
    sp = SlavePort(2, groups=[0, 0, 1], held_force=True)
    sp.observe([0.0, 0.0, 0.0], [1.0, 2.0, 0.0])
    target = sp.position([0.01, 0.01, 0.01], sp.force, [0.015, 0.0])
    # finger 0 would put 1 * 0.01 + 2 * 0.01 = 30 mJ into the environment, its budget is 15 mJ
    np.testing.assert_allclose(target, [0.005, 0.005, 0.01])
    assert sp.limited.tolist() == [True, False]
    sp.observe(target, [5.0, 5.0, 5.0])  # the force after the step does not count: it was not there
    assert sp.energy_out_j[0] == pytest.approx(0.015) and sp.budget_j[0] == pytest.approx(0.0, abs=1e-15)
    assert sp.energy_out_j[1] == 0.0
    back = sp.position([0.0, 0.0, 0.0], sp.force, [0.015, 0.0])  # a step out of the load is free
    np.testing.assert_allclose(back, 0.0)
    sp.observe(back, [0.0, 0.0, 0.0])
    assert sp.energy_in_j[0] == pytest.approx(0.05)  # 5 N m back over 5 mrad on two channels
    with pytest.raises(TeleopConfigError, match="groups"):
        SlavePort(2, groups=[0, 2])


def test_power_scale_is_the_reflection_gain_and_a_finger_without_gain_is_not_limited_at_the_hand():
    np.testing.assert_allclose(power_scale((0.3,) * 5, 3.0), 0.9)
    with pytest.raises(TeleopConfigError, match="power scaling"):
        power_scale((0.3,) * 4 + (-0.1,), 1.0)
    bus, clock = LocalBus(), SimClock()
    hand = HandChannelPort.for_hand(power_scale((0.0,) + (0.3,) * 4), None, bus, clock)
    current = np.full(svh.N_CHANNELS, 1.0)  # every channel presses, and no exo energy came
    hand.written(np.zeros(svh.N_CHANNELS))
    hand.observe(_HandState(current), 0.0)
    target = hand.target(np.full(svh.N_CHANNELS, 0.05))
    assert np.all(target[:2] == 0.05) and np.all(target[2:] == 0.0)  # the thumb (gain 0) free, the rest held
    hand.close()


@dataclass
class _HandState:
    channel_current_a: np.ndarray


def _energy_listener(bus, key, got):
    bus.subscribe(key, lambda k, p: got.append(codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p))))


def test_both_sides_exchange_their_energy_on_the_bus_and_spend_only_what_came():
    bus, clock = LocalBus(), SimClock()
    scale = power_scale((0.3,) * 5, 2.0)
    exo = ExoChannelPort(MasterPort(1e-3, 5), scale, bus, clock, publish_every=10, energy_every=5)
    hand = HandChannelPort.for_hand(scale, None, bus, clock, energy_every=5, link=LinkEmulator(0.01, 0.0))
    from_exo, from_hand = [], []
    _energy_listener(bus, topics.ENERGY_EXO, from_exo)
    _energy_listener(bus, topics.ENERGY_HAND, from_hand)
    # the hand has been handed 6 mJ (exo units) by the exo: 10 mJ at its channels
    JointStatePublisher(bus, topics.ENERGY_EXO, uhex.ACTUATOR_FULL_NAMES).put(0.0, position=[6e-3] + [0.0] * 4)
    current = np.zeros(svh.N_CHANNELS)
    current[0] = 1.0  # the thumb flexion presses: 1 A, deadband 0.05 A
    tau = svh.TORQUE_CONSTANT_NM_PER_A[0] * 0.95
    hand.written(np.zeros(svh.N_CHANNELS))
    hand.observe(_HandState(current), clock.now_s())
    q_cmd = np.full(svh.N_CHANNELS, 0.05)
    target = hand.target(q_cmd)
    assert target[0] == pytest.approx(10e-3 / tau)  # 10 mJ buys 10 mJ / tau of thumb flexion
    assert target[1] == pytest.approx(10e-3 / tau) and np.all(target[2:] == 0.05)  # its whole finger, the rest free
    assert hand.catching_up
    hand.written(target)
    for k in range(1, 31):
        clock.advance_s(1e-3)
        hand.observe(_HandState(current), clock.now_s())
        exo.observe(np.zeros(5), 1e-3)
    assert hand.slave.energy_out_j[0] == pytest.approx(10e-3) and hand.slave.budget_j[0] == pytest.approx(0.0, abs=1e-12)
    # the hand's energies leave every 5 cycles and arrive 10 ms late; the exo's every 5 calls
    assert [round(js.stamp_s, 6) for js in from_hand] == [0.0, 0.005, 0.01, 0.015, 0.02]
    assert len(from_exo) == 6 + 1 and from_hand[-1].velocity[0] == pytest.approx(10e-3)
    # the exo's budget is what the hand took in from the object (nothing yet): no torque it cannot pay for
    assert exo.master.remote_in_j.tolist() == [0.0] * 5
    hand.close()
    exo.close()

