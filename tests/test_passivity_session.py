"""The passivity layer in a lockstep session over a delayed, lossy force path (the
``--feedback-delay-ms`` / ``--packet-loss`` options): glass, 3x the reflection gains."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from exograsp.lockstep import LockstepSession
from exograsp.session_cli import register, spec_from_args
from exograsp.spec_io import load_spec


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
                              "--packet-loss", "0.1"])
    spec = spec_from_args(args)
    assert spec.teleop.feedback_delay_s == pytest.approx(0.04) and spec.teleop.feedback_loss == 0.1
