"""The passivity layer in a lockstep session over a delayed, lossy force path (the
``--feedback-delay-ms`` / ``--packet-loss`` options): glass, 3x the reflection gains."""

from __future__ import annotations

import numpy as np
import pytest

from exograsp.session import SessionConfig
from exograsp.session_cli import lockstep_session, session_config_from_args


@pytest.mark.slow
def test_every_port_stays_above_minus_1mj_over_a_delayed_lossy_link(tmp_path):
    c = SessionConfig(calibration_dir=str(tmp_path), object_name="glass", duration_s=4.0)
    c = c.with_teleop(feedback_gain=3.0, feedback_delay_s=0.06, feedback_loss=0.2)
    with lockstep_session(c) as s:
        result = s.run()
        lost, sent = s.teleop.feedback_lost, s.teleop.motor_commands.count
    assert result.min_port_energy_j.min() >= -1e-3, result.min_port_energy_j
    assert 0.15 < lost / (lost + sent) < 0.25  # a fifth of the force packets were lost
    assert np.abs(result.trace["tau_applied_nm"]).max() > 0.05  # and the feedback was on


def test_packet_loss_option_reaches_the_teleop_config():
    import argparse

    from exograsp.session_cli import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["session", "--sim", "--feedback-delay-ms", "40", "--packet-loss", "0.1"])
    config = session_config_from_args(args)
    assert config.teleop.feedback_delay_s == pytest.approx(0.04) and config.teleop.feedback_loss == 0.1
