"""The live view: ``exograsp session --view-save`` runs ``exograsp view`` beside the nodes and
its stream is a valid .rrd holding every entity group the view draws."""

from __future__ import annotations

import sys
import subprocess

import pytest

from recordings.reader import Recording
from tests.test_replay import entity_rows
from tests.test_recorder import rerun_cli
from tests.test_session import calibration_dir  # noqa: F401  (fixture)

pytestmark = pytest.mark.slow


def test_session_view_save_streams_every_entity(tmp_path, calibration_dir):  # noqa: F811
    rrd = tmp_path / "live.rrd"
    out = subprocess.run(
        [sys.executable, "-m", "exograsp", "session", "--sim", "--duration", "6", "--object", "sphere",
         "--calibration-dir", str(calibration_dir), "--out", str(tmp_path), "--view-save", str(rrd), "--json"],
        capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    verify = rerun_cli("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stdout + verify.stderr
    rows = entity_rows(rrd)
    expected = ["/hand/joint_transforms/Right_Hand_j3", "/world/object", "/world/wrist", "/world/object/shape",
                "/plots/fingers/thumb/measured/Thumb_Flexion", "/plots/fingers/thumb/commanded/Thumb_Flexion",
                "/plots/contact_currents/Pinky", "/plots/torques/reflected/Index_MCP_Flexion",
                "/plots/torques/actuator/Index_Actuator", "/plots/passivity/Thumb_Actuator/energy_j",
                "/plots/passivity/Thumb_Actuator/damping", "/plots/timing/rate_hz/hand_channel_states",
                "/plots/timing/latency_ms/hand_commands", "/plots/operator/q_rad/Index_MCP_Flexion",
                "/episodes", "/plots/episode/active", "/operator/joint_transforms/UHEx_Index_PIP_Flexion",
                "/operator/linkage/Index", "/operator/linkage/Thumb/torque"]
    missing = [e for e in expected if not rows.get(e)]
    assert not missing, (missing, sorted(rows))
    assert any(e.startswith("/plots/status/") for e in rows)
    assert any(e.startswith("/hand/") and "visual" in e for e in rows) or any("svh" in e for e in rows)
    # decimated to 30 Hz: a 200 Hz topic gives at most 30/200 of its recorded messages as rows
    # (the view also runs through start-up and shutdown, so count against the recording)
    with Recording(next(p for p in tmp_path.glob("*.mcap") if not p.name.endswith(".edits.mcap"))) as rec:
        recorded = rec.message_counts["exograsp/hand/channel_states"]
    assert 0 < rows["/plots/contact_currents/Pinky"] <= recorded * 30 / 200 * 1.1 + 5, recorded
    assert any(e.startswith("/container/") for e in rows)  # the blueprint was sent


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_the_view_stops_on_a_signal_and_closes_its_rrd(tmp_path, sig):
    """SIGINT or SIGTERM ends ``exograsp view --save`` within seconds, the stream closed (the
    .rrd verifies: it has its footer) and the "stopped" line printed; a stuck node would be
    killed by the session after 10 s and leave an .rrd without a footer."""
    import json
    import signal
    import time

    rrd = tmp_path / "alone.rrd"
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", "view", "--save", str(rrd), "--listen",
                             "tcp/127.0.0.1:0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert json.loads(proc.stdout.readline())["event"] == "ready"
        time.sleep(0.5)
        t0 = time.monotonic()
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=10)
        assert time.monotonic() - t0 < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    events = [json.loads(line)["event"] for line in out.splitlines() if line.startswith("{")]
    assert events[-2:] == ["stopping", "stopped"], out
    verify = rerun_cli("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stdout + verify.stderr
