"""The passivity layer in lockstep and real-time sessions over a delayed, lossy link (the
``--feedback-delay-ms`` / ``--packet-loss`` options), one-port and two-port (``--two-port``):
glass, 3x the reflection gains."""

from __future__ import annotations

import argparse
import io

import numpy as np
import pytest

from exograsp.lockstep import LockstepSession
from exograsp.session import RealtimeSession
from exograsp.session_cli import register, spec_from_args
from exograsp.sim_scenario import virtual_calibration
from exograsp.spec_io import load_spec
from recordings.reader import Recording
from recordings.recorder import new_session_id
from teleop.bus import codec, topics
from teleop.nodes.channel_ports import ExoChannelPort, HandChannelPort


@pytest.mark.slow
def test_every_port_stays_above_minus_1mj_over_a_delayed_lossy_link(tmp_path):
    spec = load_spec(values={"operator.calibration_dir": str(tmp_path), "scenario.object.name": "glass",
                             "session.duration_s": 4.0, "teleop.feedback_gain": 3.0,
                             "teleop.feedback_delay_s": 0.06, "teleop.feedback_loss": 0.2})
    with LockstepSession(spec) as s:
        result = s.run()
        lost, sent = s.teleop.feedback_lost, s.teleop.motor_commands.count
    assert result.min_port_energy_j.min() >= -1e-3, result.min_port_energy_j
    assert 0.15 < lost / (lost + sent) < 0.25  # a fifth of the force packets were lost
    assert np.abs(result.trace["tau_applied_nm"]).max() > 0.05  # and the feedback was on


def test_delay_and_packet_loss_options_reach_the_spec(tmp_path):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["session", "--sim", "--out", str(tmp_path), "--feedback-delay-ms", "40",
                              "--packet-loss", "0.1", "--two-port"])
    spec = spec_from_args(args)
    assert spec.teleop.feedback_delay_s == pytest.approx(0.04) and spec.teleop.feedback_loss == 0.1
    assert spec.teleop.passivity.two_port
    assert not spec_from_args(parser.parse_args(["session", "--sim", "--out", str(tmp_path)])).teleop.passivity.two_port


@pytest.mark.slow
def test_the_two_port_exchanges_energy_over_the_delayed_lossy_link_and_keeps_the_bound(tmp_path):
    """``teleop.passivity.two_port`` over 60 ms and 20 % loss (the ``--two-port``,
    ``--feedback-delay-ms``, ``--packet-loss`` options): both energy topics flow, the hand's
    arrives 60 ms late with a fifth lost, and the exo port and the channel stay passive."""
    spec = load_spec(values={"operator.calibration_dir": str(tmp_path), "scenario.object.name": "glass",
                             "session.duration_s": 3.0, "teleop.feedback_gain": 3.0, "teleop.passivity.two_port": True,
                             "teleop.feedback_delay_s": 0.06, "teleop.feedback_loss": 0.2})
    got: dict = {topics.ENERGY_EXO: [], topics.ENERGY_HAND: []}
    with LockstepSession(spec) as s:
        for key in got:
            s.bus.subscribe(key, lambda k, p, s=s: got[k].append(
                (s.clock.now_s(), codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p)))))
        result = s.run()
        exo, hand = s.port, s.hand.channel_port
    assert isinstance(exo, ExoChannelPort) and isinstance(hand, HandChannelPort)
    assert len(got[topics.ENERGY_EXO]) == 600  # 200 Hz for 3 s
    assert hand.link.sent == 600 and 0.15 < hand.link.lost / hand.link.sent < 0.25
    assert len(got[topics.ENERGY_HAND]) == hand.link.sent - hand.link.lost - hand.link.in_flight
    assert 0 < hand.link.in_flight <= 12  # still on the 60 ms link
    lag_s = np.array([now - js.stamp_s for now, js in got[topics.ENERGY_HAND]])
    assert np.all(np.abs(lag_s - 0.06) < 1.5e-3), (lag_s.min(), lag_s.max())
    # the energies are real and reached the other side (cumulative, the newest received)
    np.testing.assert_allclose(exo.master.remote_in_j, got[topics.ENERGY_HAND][-1][1].position * exo.scale)
    np.testing.assert_allclose(hand.slave.remote_in_j, got[topics.ENERGY_EXO][-1][1].position / hand.scale)
    assert exo.master.energy_in_j.max() > 1e-3 and hand.slave.energy_out_j.max() > 1e-3
    # the bound: the exo ports, the hand's budget and the channel by both sides' books
    assert result.min_port_energy_j.min() >= -1e-3, result.min_port_energy_j
    assert hand.slave.budget_j.min() >= -1e-9 and hand.limited_steps.sum() > 0  # the hand's PC acted
    m, h = exo.master.pc.observer, hand.slave
    channel_j = m.energy_in_j - m.energy_out_j + exo.scale * (h._energy_in_j - h.energy_out_j)
    assert channel_j.min() >= -1e-3, channel_j
    assert np.abs(result.trace["tau_applied_nm"]).max() > 0.05  # and the feedback was on


@pytest.mark.slow
def test_a_realtime_two_port_session_exchanges_energy_through_the_delayed_lossy_link(tmp_path):
    """The same options in a real-time session (one process per node, loopback Zenoh): the
    recording holds both energy streams, the hand's 60 ms behind its stamps and a fifth lost;
    every exo port stays above -1 mJ and the hand's budget is kept (measured: -0.0008 mJ)."""
    spec = load_spec(values={"operator.calibration_dir": str(tmp_path / "calibration"), "scenario.object.name": "glass",
                             "session.duration_s": 4.0, "teleop.feedback_gain": 3.0, "teleop.passivity.two_port": True,
                             "teleop.feedback_delay_s": 0.06, "teleop.feedback_loss": 0.2})
    result = RealtimeSession(spec, out_dir=tmp_path, session_id=new_session_id(), status_stream=io.StringIO(),
                             calibrate=virtual_calibration).run()
    assert not result.died, result.died
    exo, hand = result.summaries["exo"]["passivity"], result.summaries["hand"]["two_port"]
    assert min(exo["min_energy_mj"]) >= -1.0, exo
    assert min(hand["budget_mj"]) >= -1e-6 and 0.15 < hand["link"]["lost"] / hand["link"]["sent"] < 0.25
    assert exo["two_port"]["received"] > 0 and hand["received"] > 0
    with Recording(result.recording) as rec:
        from_exo, from_hand = rec.joint_states(topics.ENERGY_EXO), rec.joint_states(topics.ENERGY_HAND)
    assert from_exo.stamp_s.size > 0.8 * 200 * 4.0 and from_hand.stamp_s.size > 0.6 * 200 * 4.0
    # the recorder's receive time minus the sender's stamp (one monotonic clock): the hand's
    # never arrives sooner than the injected 60 ms, the exo's undelayed one does (the
    # recorder itself lags by up to ~1 s on a loaded machine, so only the minimum says this)
    assert (from_hand.log_time_ns * 1e-9 - from_hand.stamp_s).min() >= 0.06
    assert (from_exo.log_time_ns * 1e-9 - from_exo.stamp_s).min() < 0.02
    assert from_hand.position.max() > 0 or from_hand.velocity.max() > 1e-3  # energy really flowed
