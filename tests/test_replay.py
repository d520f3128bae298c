"""Replay: a recording → .rrd that Rerun verifies, with the hand, plots and episode markers."""

from __future__ import annotations

import re
from collections import Counter

import pytest

from exograsp.cli import main
from recordings.errors import RecordingError
from recordings.reader import Recording
from recordings.replay import replay
from sim_backend.svh_model import urdf_path
from teleop.bus import topics
from hardware import uhex
from tests.test_recorder import record_lockstep, rerun_cli


def entity_rows(rrd) -> Counter:
    """Entity path → number of rows, from ``rerun rrd print``."""
    out = rerun_cli("rrd", "print", str(rrd))
    assert out.returncode == 0, out.stderr
    rows: Counter = Counter()
    for m in re.finditer(r"with (\d+) rows \([^)]*\) - (\S+) -", out.stdout):
        rows[m.group(2)] += int(m.group(1))
    return rows


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "s.mcap"
    record_lockstep(path, 2.0, {20: "s", 100: "m", 200: "e", 250: "s", 300: "d"}, urdf=urdf_path())
    return path


def test_replay_saves_a_verified_rrd_with_hand_plots_and_markers(recording, tmp_path):
    out = tmp_path / "r.rrd"
    assert main(["replay", str(recording), "--save", str(out)]) == 0
    verify = rerun_cli("rrd", "verify", str(out))
    assert verify.returncode == 0, verify.stdout + verify.stderr
    rows = entity_rows(out)
    with Recording(recording) as rec:
        n = rec.message_counts
        hand_names = rec.joint_states(topics.HAND_JOINT_STATES).names
    assert len(hand_names) == 20
    for name in hand_names:  # every joint animated at every recorded hand state
        assert rows[f"/hand/joint_transforms/{name}"] == n[topics.HAND_JOINT_STATES]
    assert any(e.startswith("/hand/svh_right_hand/") for e in rows)  # the URDF geometry
    assert rows["/hand/mount"] == 1  # the root link hung under the recorded wrist pose
    assert rows["/plots/contact_currents/Thumb_Flexion"] == n[topics.HAND_CHANNEL_STATES]
    assert rows["/plots/fingers/thumb/measured/Thumb_Flexion"] == n[topics.HAND_CHANNEL_STATES]
    assert rows["/plots/fingers/index/commanded/Index_Finger_Proximal"] == n[topics.HAND_COMMANDS]
    assert rows["/plots/fingers/spread/commanded/Finger_Spread"] == n[topics.HAND_COMMANDS]
    assert rows["/plots/operator/q_rad/Thumb_CMC_Flexion"] == n[topics.EXO_JOINT_STATES]
    assert rows["/plots/passivity/Thumb_Actuator/energy_j"] == n[topics.PASSIVITY]
    assert rows["/plots/passivity/Little_Actuator/damping"] == n[topics.PASSIVITY]
    assert rows["/plots/torques/actuator/Index_Actuator"] == n[topics.EXO_MOTOR_STATES]
    assert rows["/plots/torques/reflected/Index_MCP_Flexion"] == n[topics.FEEDBACK]
    assert rows["/plots/timing/rate_hz/hand_commands"] == n[topics.HAND_COMMANDS] - 1
    assert rows["/plots/timing/latency_ms/hand_channel_states"] == n[topics.HAND_CHANNEL_STATES]
    assert rows["/plots/status/traffic/latency_ms/p99"] == n[topics.STATUS] == 20  # 10 Hz for 2 s
    assert rows["/world/object"] == n[topics.OBJECT_POSE]
    assert rows["/world/object/shape"] == 1  # the sphere of the object metadata
    assert rows["/episodes"] == n[topics.EVENTS] == 5
    assert rows["/episodes/stable_grasps"] == 1
    assert rows["/plots/episode/active"] == 4  # two episodes, a start and a stop each
    for name in uhex.JOINT_FULL_NAMES:  # the operator's hand animated at every exo joint state
        assert rows[f"/operator/joint_transforms/{name}"] == n[topics.EXO_JOINT_STATES]
    assert 55 <= rows["/operator/linkage/Index"] <= 62  # the linkage drawn at 30 Hz for 2 s
    assert 55 <= rows["/operator/linkage/Index/torque"] <= 62
    assert any(e.startswith("/container/") for e in rows) and any(e.startswith("/view/") for e in rows)  # blueprint


def test_replay_in_small_chunks_equals_one_chunk_and_start_end_cut_it(recording, tmp_path):
    import rerun as rr

    from recordings.replay import log_recording

    def rows_of(name, **kw):
        out = tmp_path / f"{name}.rrd"
        with Recording(recording) as rec:
            stream = rr.RecordingStream("t", recording_id=name)
            stream.save(out)
            summary = log_recording(rec, stream, **kw)
            stream.flush()
            stream.disconnect()
        return summary, entity_rows(out)

    def data(rows):  # without the blueprint (its ids are random)
        return {e: n for e, n in rows.items() if not e.startswith(("/container/", "/view/"))}

    _, whole = rows_of("whole")
    _, chunked = rows_of("chunked", chunk_rows=500)  # many flushes: the same rows
    assert data(chunked) == data(whole)
    _, per_entity = rows_of("per_entity", entity_rows=7)  # entities sent on their own: the same rows
    assert data(per_entity) == data(whole)
    with Recording(recording) as rec:
        t0 = rec.start_ns
        cmd_t = rec.joint_states(topics.HAND_COMMANDS).log_time_ns
        ep1 = {ep.index: ep for ep in rec.episodes()}[1]
        ep_t = rec.joint_states(topics.HAND_CHANNEL_STATES).log_time_ns
    _, part = rows_of("part", start="0.5", end="1.0")
    expected = int(((cmd_t >= t0 + 500_000_000) & (cmd_t < t0 + 1_000_000_000)).sum())
    assert 0 < part["/plots/fingers/thumb/commanded/Thumb_Flexion"] == expected
    summary, episode = rows_of("episode", start="e1", end="e1")
    expected = int(((ep_t >= ep1.start_ns) & (ep_t <= ep1.stop_ns)).sum())
    assert 0 < episode["/plots/contact_currents/Pinky"] == expected
    _, decimated = rows_of("decimated", rate_hz=30.0)
    n = decimated["/plots/contact_currents/Pinky"]
    assert 55 <= n <= 62  # 2 s at 30 Hz of a 200 Hz topic
    with Recording(recording) as rec, pytest.raises(RecordingError, match="episode"):
        log_recording(rec, rr.RecordingStream("x"), start="e7")


def test_replay_without_urdf_still_plots(tmp_path):
    path = tmp_path / "n.mcap"
    record_lockstep(path, 0.3, urdf=None)
    summary = replay(path, save=tmp_path / "n.rrd")
    assert summary["joints_animated"] == [] and "plots/contact_currents/Pinky" in summary["entities"]
    assert rerun_cli("rrd", "verify", str(tmp_path / "n.rrd")).returncode == 0


def test_replay_refuses_existing_output_and_bad_inputs(recording, tmp_path, capsys):
    out = tmp_path / "x.rrd"
    out.write_bytes(b"keep")
    assert main(["replay", str(recording), "--save", str(out)]) == 1
    assert "--force" in capsys.readouterr().err and out.read_bytes() == b"keep"
    assert main(["replay", str(recording), "--save", str(out), "--force"]) == 0
    truncated = tmp_path / "t.mcap"
    truncated.write_bytes(recording.read_bytes()[:5000])
    with pytest.raises(RecordingError, match="repair"):
        replay(truncated, save=tmp_path / "t.rrd")
    assert not (tmp_path / "t.rrd").exists()
