"""A real-time session through both real drivers (svh-serial, uhex-can) and their emulators:
its recording passes the checks of a simulated one (``rerun mcap check``, every contract
topic present, a replay that ``rerun rrd verify`` accepts), and the devices really were
driven (targets in range on the wire, torques on the bus)."""

from __future__ import annotations

import io
import json
import os
import random
import subprocess
import sys

import numpy as np
import pytest

from exograsp.cli import main
from exograsp.operator_calibration import save_calibration
from exograsp.paths import calibration_path
from exograsp.session import RealtimeSession
from exograsp.sim_scenario import virtual_calibration
from exograsp.spec_io import load_spec
from hardware import svh
from recordings.reader import Recording
from recordings.recorder import new_session_id
from teleop.bus import topics
from tests.device_helpers import free_udp_port
from tests.test_recorder import assert_rerun_check_ok, rerun_cli

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

CONTRACT = (topics.EXO_JOINT_STATES, topics.EXO_MOTOR_STATES, topics.EXO_MOTOR_COMMANDS, topics.HAND_JOINT_STATES,
            topics.HAND_CHANNEL_STATES, topics.HAND_COMMANDS, topics.PASSIVITY, topics.FEEDBACK, topics.STATUS)


def _emulator(*args) -> subprocess.Popen:
    """``exograsp emulate ...`` in its own process (as a device is: no GIL shared with the session)."""
    return subprocess.Popen([sys.executable, "-m", "exograsp", "emulate", *args, "--duration", "200"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ})


def _stop(proc: subprocess.Popen) -> dict:
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])


def test_a_realtime_session_through_both_real_drivers_records_like_a_simulated_one(tmp_path):
    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    udp_port = free_udp_port()
    calibration_dir = tmp_path / "calibration"
    virtual = load_spec(values={"operator.calibration_dir": str(calibration_dir)})  # the operator the emulator wears
    save_calibration(calibration_path(virtual), *virtual_calibration(virtual))
    hand_emu = _emulator("svh", "--link", str(tmp_path / "svh"), "--speed-gain", "100", "--seed", "5")
    exo_emu = _emulator("uhex", "--can-interface", "udp_multicast", "--can-channel", group, "--can-udp-port",
                        str(udp_port), "--program", "glass_wrap", "--state-hz", "200")
    try:
        assert hand_emu.stdout.readline().strip() == str(tmp_path / "svh")
        assert exo_emu.stdout.readline().split() == ["udp_multicast", group]
        spec = load_spec(values={
            "operator.calibration_dir": str(calibration_dir), "session.duration_s": 5.0,
            "hand.driver": "svh-serial", "hand.options.port": str(tmp_path / "svh"),
            "exo.driver": "uhex-can", "exo.options.interface": "udp_multicast", "exo.options.channel": group,
            "exo.options.udp_port": udp_port,
            # this machine is shared by many test runs: generous staleness limits
            "exo.options.heartbeat_timeout_s": 5.0, "exo.options.state_timeout_s": 5.0,
            "exo.options.connect_timeout_s": 10.0, "hand.options.lost_after_s": 5.0,
            "hand.options.reply_timeout_s": 0.2, "hand.options.command_retries": 10,
            # the emulators stand in for devices with their own CPUs: no real-time priority over them
            "process.low_level_fifo_priority": 0, "process.teleop_fifo_priority": 0, "process.low_level_nice": 0,
            "process.ready_timeout_s": 240.0,  # homing takes seconds of round trips; many on a loaded machine
        })
        out = io.StringIO()
        result = RealtimeSession(spec, out_dir=tmp_path, session_id=new_session_id(), status_stream=out).run()
        assert result.died == {}, out.getvalue()[-3000:]
    finally:
        hand_stats, exo_stats = _stop(hand_emu), _stop(exo_emu)
    # the devices were driven: all-channel targets on the serial line, torques on the bus
    assert hand_stats["commands"]["SET_CONTROL_COMMAND_ALL"] > 500 and hand_stats["rejected"] == {}, hand_stats
    assert exo_stats["commands"] > 1000 and exo_stats["rejects"] == {}, exo_stats

    recording = result.recording
    assert_rerun_check_ok(rerun_cli("mcap", "check", str(recording)), CONTRACT)
    with Recording(recording) as rec:
        counts = rec.message_counts
        channels = rec.joint_states(topics.HAND_CHANNEL_STATES)
        commands = rec.joint_states(topics.HAND_COMMANDS)
        meta = rec.metadata()
    assert all(counts.get(t, 0) > 0 for t in CONTRACT), counts
    assert meta["session"]["hand_driver"] == "svh-serial" and meta["session"]["exo_driver"] == "uhex-can"
    assert channels.names == svh.CHANNEL_FULL_NAMES and np.isfinite(channels.position).all()
    # the homed hand reports angles inside its range, and follows its commands
    assert (channels.position >= 0).all() and (channels.position <= svh.CHANNEL_UPPER_RAD + 0.01).all()
    assert np.ptp(commands.position, axis=0).max() > 0.05  # the operator's motion reached the hand
    rrd = tmp_path / "replay.rrd"
    assert main(["replay", str(recording), "--save", str(rrd)]) == 0
    verify = rerun_cli("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stdout + verify.stderr

