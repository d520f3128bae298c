"""Process-level sessions: recorder, hand, exo and teleop nodes as separate processes on
loopback Zenoh (``exograsp.session.RealtimeSession``), and the ``exograsp session`` command."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from exograsp.paths import calibration_path
from exograsp.session import RealtimeSession
from exograsp.sim_scenario import virtual_calibration
from exograsp.spec_io import load_spec
from recordings.recorder import new_session_id
from teleop.bus import topics
from exograsp.operator_calibration import save_calibration

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("calibration")
    c = load_spec(values={"operator.calibration_dir": str(d)})
    save_calibration(calibration_path(c), *virtual_calibration(c))
    return d


def test_killing_the_exo_node_holds_the_hand_and_zeroes_the_feedback(tmp_path, calibration_dir):
    from recordings.reader import Recording

    # the teleop node in a process of its own (by default it runs in the exo's, and dies with it)
    config = load_spec(values={"operator.calibration_dir": str(calibration_dir), "session.duration_s": 7.0,
                               "process.max_restarts": 0,  # the kill is not undone: the hold is what is shown
                               "scenario.object.name": "glass", "process.teleop_in": "own"})
    out = io.StringIO()
    session = RealtimeSession(config, out_dir=tmp_path, session_id=new_session_id(), status_stream=out)
    killed = {}

    def on_tick(t_s, s) -> None:
        if t_s >= 4.0 and not killed:
            killed["t"] = time.perf_counter()  # the nodes' WallClock (CLOCK_MONOTONIC)
            os.kill(s.children["exo"].proc.pid, signal.SIGKILL)

    result = session.run(on_tick=on_tick)
    assert result.died.get("exo") == -signal.SIGKILL
    assert set(result.died) == {"exo"}, result.died
    assert "exo node exited" in out.getvalue()
    t_kill = killed["t"]
    timeout_s = config.teleop.exo_timeout_s

    # the session reports it: a watchdog event and the status of the teleop node
    # (on a loaded machine a stream may also go stale for a moment before the kill: look after it)
    stale = [e for e in result.events if e.get("kind") == "watchdog" and e.get("expired") and e["stamp_s"] > t_kill]
    assert stale and stale[0]["stream"] == topics.EXO_JOINT_STATES, result.events
    t_stale = stale[0]["stamp_s"]
    assert t_kill < t_stale < t_kill + timeout_s + 0.3  # within the timeout (+ a loaded machine's delay)
    late = [s for s in result.statuses if s["stamp_s"] > t_stale + 0.05]
    assert late and all(s["watchdogs"]["exo"]["expired"] for s in late)
    assert all(s["hand_command"] == "held" and s["feedback"] == "zeroed" for s in late)
    assert "exo:STALE" in out.getvalue()
    # before the kill the loop ran with feedback
    before = [s for s in result.statuses if s["stamp_s"] < t_kill - 0.5]
    assert before and all(s["feedback"] == "on" for s in before[-5:])

    # the recording shows the hold and the vanished feedback
    assert result.recording.exists()
    with Recording(result.recording) as rec:
        cmd = rec.joint_states(topics.HAND_COMMANDS)
        fb = rec.joint_states(topics.FEEDBACK)
        motor = rec.joint_states(topics.EXO_MOTOR_COMMANDS)
    # by the teleop node's own stamps (the recorder's receive times lag on a loaded machine)
    t_after = t_stale + 0.05
    after = cmd.stamp_s > t_after
    assert after.sum() > 50
    held = cmd.position[after]
    np.testing.assert_allclose(held, np.broadcast_to(held[0], held.shape))
    assert np.all(fb.effort[fb.stamp_s > t_after] == 0.0)
    assert np.all(motor.effort[motor.stamp_s > t_after] == 0.0)
    ran = (fb.log_time_ns < t_kill * 1e9) & (fb.log_time_ns > (t_kill - 1.0) * 1e9)
    assert np.abs(fb.effort[ran]).max() > 0.0  # there was feedback to lose


def test_session_command_lockstep_writes_a_replayable_recording(tmp_path, calibration_dir):
    from recordings.reader import Recording

    proc = subprocess.run(
        [sys.executable, "-m", "exograsp", "session", "--sim", "--lockstep", "--duration", "1.5", "--seed", "2",
         "--object", "glass", "--out", str(tmp_path), "--calibration-dir", str(calibration_dir), "--json"],
        capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("{")))
    assert summary["mode"] == "lockstep" and summary["cycles"] == 1500
    recording = next(tmp_path.glob("*.mcap"))
    assert f"exograsp replay {recording}" in proc.stdout
    with Recording(recording) as rec:
        counts = rec.message_counts
        meta = rec.metadata()
    assert counts[topics.HAND_COMMANDS] == 150 and counts[topics.EXO_JOINT_STATES] == 300
    assert counts[topics.PASSIVITY] == 150 and counts[topics.STATUS] >= 14
    assert "calibration" in meta and "session" in meta
