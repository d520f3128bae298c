"""Export round trip: the Parquet rows equal the recorded states at the marked instants."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from exograsp.cli import main
from recordings.errors import OutputExistsError, RecordingError
from recordings.export import COLUMNS, ExportFilter, export
from recordings.reader import Recording
from recordings.traffic import joint_values
from teleop.bus import topics
from tests.test_recorder import META, record_lockstep

# tick i is at i * 5 ms: episode 0 (success, marks at 1.0 s and 1.2 s), episode 1 discarded,
# episode 2 (failure, mark at 3.0 s)
SCRIPT = {100: "s", 200: "m", 240: "m", 300: "e", 400: "s", 450: "m", 480: "d", 560: "s", 600: "m", 700: "f"}


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sessions")
    record_lockstep(folder / "a.mcap", 4.0, SCRIPT, label="large_diameter")
    record_lockstep(folder / "b.mcap", 4.0, SCRIPT, label="tripod",
                    metadata={**META, "object": {"name": "glass", "height_m": 0.12}})
    return folder


def test_rows_equal_the_recorded_states_at_the_marks(sessions, tmp_path):
    parquet = export([sessions], tmp_path / "out", progress=False)
    table = pq.read_table(parquet)
    assert [c for c, _, _ in COLUMNS] == table.column_names
    rows = table.to_pylist()
    assert len(rows) == 6  # 3 kept marks per session; the discarded episode's mark is excluded
    assert [(r["source_file"], r["episode"], r["mark"], r["outcome"]) for r in rows] == [
        ("a.mcap", 0, 0, "success"), ("a.mcap", 0, 1, "success"), ("a.mcap", 2, 0, "failure"),
        ("b.mcap", 0, 0, "success"), ("b.mcap", 0, 1, "success"), ("b.mcap", 2, 0, "failure")]
    assert [r["t_s"] for r in rows[:3]] == pytest.approx([1.0, 1.2, 3.0], abs=1e-9)
    for r in rows:
        with Recording(sessions / r["source_file"]) as rec:
            assert r["session_id"] == rec.session_id
            for topic, col, field in [(topics.HAND_JOINT_STATES, "hand_q_rad", "position"),
                                      (topics.HAND_JOINT_STATES, "hand_tau_nm", "effort"),
                                      (topics.HAND_CHANNEL_STATES, "channel_q_rad", "position"),
                                      (topics.HAND_CHANNEL_STATES, "channel_current_a", "effort"),
                                      (topics.EXO_JOINT_STATES, "operator_q_rad", "position")]:
                series = rec.joint_states(topic)
                i = series.index_at(r["log_time_ns"])
                np.testing.assert_array_equal(r[col], getattr(series, field)[i])  # bit-exact
        # and the value is the traffic's known function of the mark time (states are sent before keys)
        phase = sum(map(ord, topics.HAND_JOINT_STATES)) % 7
        np.testing.assert_allclose(r["hand_q_rad"], joint_values(r["t_s"], 20, phase), atol=1e-12)
        assert r["hand_state_age_s"] == 0.0
        assert len(r["object_pos_m"]) == 3 and len(r["object_quat_wxyz"]) == 4
    assert {r["label"] for r in rows[:3]} == {"large_diameter"} and rows[3]["label"] == "tripod"
    assert rows[0]["object_name"] == "sphere" and json.loads(rows[0]["object_params"]) == {"radius_m": 0.035}
    assert rows[3]["object_name"] == "glass" and json.loads(rows[3]["object_params"]) == {"height_m": 0.12}
    names = json.loads(table.schema.metadata[b"exograsp.hand_joint_names"])
    assert names == list(topics.TOPICS[topics.HAND_JOINT_STATES].names)
    card = (parquet.parent / "DATASET.md").read_text()
    assert "6 stable grasps from 2 session(s)" in card and "`tripod`: 3" in card and "hand_q_rad" in card


def test_filters_and_label_edits_apply(sessions, tmp_path):
    out = export([sessions / "a.mcap"], tmp_path / "s", ExportFilter(outcome="success"), progress=False)
    assert pq.read_table(out).num_rows == 2
    out = export([sessions], tmp_path / "t", ExportFilter(label="tripod"), progress=False)
    assert set(pq.read_table(out).column("source_file").to_pylist()) == {"b.mcap"}
    copy = tmp_path / "c.mcap"
    copy.write_bytes((sessions / "a.mcap").read_bytes())
    assert main(["recordings", "label", str(copy), "2", "lateral"]) == 0
    assert main(["export", str(copy), "--out", str(tmp_path / "u"), "--label", "lateral"]) == 0
    rows = pq.read_table(tmp_path / "u" / "demonstrations.parquet").to_pylist()
    assert [(r["episode"], r["label"]) for r in rows] == [(2, "feix_16_lateral")]


def test_export_refuses_to_overwrite_and_reports_bad_inputs(sessions, tmp_path, capsys):
    export([sessions / "a.mcap"], tmp_path / "o", progress=False)
    with pytest.raises(OutputExistsError):
        export([sessions / "a.mcap"], tmp_path / "o", progress=False)
    export([sessions / "a.mcap"], tmp_path / "o", progress=False, force=True)
    with pytest.raises(RecordingError, match="no .mcap recordings"):
        export([tmp_path / "o"], tmp_path / "p", progress=False)
    foreign = tmp_path / "f.mcap"
    foreign.write_text("not mcap")
    assert main(["export", str(foreign), "--out", str(tmp_path / "q")]) == 1
    assert "not an MCAP file" in capsys.readouterr().err
    with pytest.raises(RecordingError, match="--max-age must be >= 0 s"):
        ExportFilter(max_age_s=-1.0)


def test_export_of_a_simulated_hand_session_matches_the_physics(tmp_path):
    """The real hand node (MuJoCo SVH closing on a sphere) in lockstep, recorded and exported:
    each exported configuration is the state the node published at the mark, and the fingers
    really moved between the two marks."""
    from hardware import svh
    from hardware.clock import SimClock
    from recordings.keys import KeyEvents
    from recordings.recorder import Recorder
    from sim_backend.sim_hand import SimHand
    from sim_backend.svh_model import urdf_path
    from teleop.bus import codec
    from teleop.bus import LocalBus
    from teleop.nodes.hand_node import HandNode
    from teleop.runner import run_lockstep

    clock = SimClock()
    path = tmp_path / "sim.mcap"
    published = {}
    with LocalBus() as bus:
        recorder = Recorder(bus, path, {"object": {"name": "sphere", "radius_m": 0.035}}, clock, urdf=urdf_path())
        bus.subscribe(topics.HAND_JOINT_STATES, lambda k, p: published.__setitem__(clock.now_s(), p))
        node = HandNode(SimHand(obj="sphere", clock=clock), bus, clock)
        keys = KeyEvents(bus, clock, label="power_sphere")
        commands = bus.publisher(topics.HAND_COMMANDS)
        script = {100: "s", 400: "m", 1100: "m", 1200: "e"}  # in 1 ms cycles

        def on_cycle(k: int) -> None:
            if k % 10 == 0:  # 100 Hz: close every channel to 60 % of its range over 1 s
                target = svh.CHANNEL_UPPER_RAD * 0.6 * min(1.0, k / 1000)
                commands.put(codec.encode(codec.JOINT_STATE, codec.joint_state((), position=target,
                                                                                   stamp_s=clock.now_s())))
            for key in script.get(k, ""):
                keys.handle_key(key)

        run_lockstep([node], clock, 1.3, on_cycle=on_cycle)
        node.close()
        stats = recorder.close()
    assert stats[topics.HAND_JOINT_STATES].dropped == 0
    rows = pq.read_table(export([path], tmp_path / "out", progress=False)).to_pylist()
    assert [(r["episode"], r["mark"], r["label"], r["object_name"]) for r in rows] == [
        (0, 0, "power_sphere", "sphere"), (0, 1, "power_sphere", "sphere")]
    for r in rows:
        t_state = max(t for t in published if t <= r["log_time_ns"] * 1e-9 + 1e-12)
        msg = codec.decode(codec.JOINT_STATE, published[t_state])
        np.testing.assert_array_equal(r["hand_q_rad"], msg.position)
        assert 0.0 <= r["hand_state_age_s"] <= 0.005 + 1e-9  # states at 200 Hz
        assert r["operator_q_rad"] is None  # no exoskeleton in this session
    moved = np.array(rows[1]["channel_q_rad"]) - np.array(rows[0]["channel_q_rad"])
    assert moved[topics.TOPICS[topics.HAND_CHANNEL_STATES].names.index("Right_Hand_Index_Finger_Proximal")] > 0.1


def test_documented_columns_are_the_parquet_schema_in_order():
    from recordings.export import _schema

    schema = _schema({"hand_q_rad": ["j"] * 20, "channel_q_rad": ["c"] * 9, "operator_q_rad": ["o"] * 14})
    assert schema.names == [c for c, _, _ in COLUMNS]
    for (name, kind, _), field in zip(COLUMNS, schema):
        if kind.startswith("list<float64>["):
            assert field.type.list_size == int(kind.split("[")[1].split("]")[0]), name
