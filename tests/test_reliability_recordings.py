"""Every bad input to the recordings commands: one ``error:`` line, exit 1, nothing half-written.

Each test names the finding of issue 14 it covers; each failed before the fix."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from exograsp.cli import main
from recordings.episodes import read_edits, sidecar_path
from recordings.errors import RecordingError
from recordings.mcap_writer import SessionWriter
from recordings.reader import Recording
from recordings.replay import check_display
from teleop.bus import codec, topics
from tests.test_export import SCRIPT
from tests.test_recorder import record_lockstep


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory) -> Path:
    """4 s: episode 0 (success, marks at 1.0 and 1.2 s), 1 discarded, 2 (failure, mark at 3.0 s)."""
    path = tmp_path_factory.mktemp("rec") / "g.mcap"
    record_lockstep(path, 4.0, SCRIPT, label="feix_01_large_diameter")
    return path


@pytest.fixture
def rec(rec_path, tmp_path) -> Path:
    """A fresh copy of the recording, without edits."""
    copy = tmp_path / "g.mcap"
    copy.write_bytes(rec_path.read_bytes())
    return copy


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "Traceback" not in err, err
    return err


# -- export ------------------------------------------------------------------------------
def test_export_out_on_an_existing_file_or_under_a_file_is_one_error_line(rec, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["export", str(rec), "--out", str(f)]) == 1
    assert "exists and is not a folder" in _err(capsys)
    assert main(["export", str(rec), "--out", str(f / "sub")]) == 1
    assert "cannot create the output folder" in _err(capsys)
    assert f.read_text() == "x"


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_export_max_age_must_be_finite_and_not_negative(rec, tmp_path, capsys, value):
    assert main(["export", str(rec), "--out", str(tmp_path / "o"), "--max-age", value]) == 1
    assert "--max-age must be" in _err(capsys)
    assert not (tmp_path / "o" / "demonstrations.parquet").exists()


def test_export_label_and_outcome_filters_are_checked_and_take_feix_names(rec, tmp_path, capsys):
    assert main(["export", str(rec), "--out", str(tmp_path / "o"), "--label", "large_diameter"]) == 0
    assert pq.read_table(tmp_path / "o" / "demonstrations.parquet").num_rows == 3
    assert main(["export", str(rec), "--out", str(tmp_path / "p"), "--label", "1", "--outcome", "success"]) == 0
    assert pq.read_table(tmp_path / "p" / "demonstrations.parquet").num_rows == 2
    assert main(["export", str(rec), "--out", str(tmp_path / "q"), "--outcome", "sucess"]) == 1
    assert "outcome 'sucess' is unknown; valid: success, failure" in _err(capsys)
    assert main(["export", str(rec), "--out", str(tmp_path / "q"), "--label", "large_diametre"]) == 1
    assert "not a Feix grasp" in _err(capsys)


def test_a_glob_with_sidecars_exports_and_a_sidecar_is_never_a_recording(rec, tmp_path, capsys):
    assert main(["recordings", "label", str(rec), "0", "power_sphere"]) == 0
    files = sorted(str(p) for p in rec.parent.glob("*.mcap"))  # what the shell's sessions/*.mcap gives
    assert any(f.endswith(".edits.mcap") for f in files)
    capsys.readouterr()
    assert main(["export", *files, "--out", str(tmp_path / "o")]) == 0
    table = pq.read_table(tmp_path / "o" / "demonstrations.parquet")
    assert set(table.column("source_file").to_pylist()) == {"g.mcap"}
    with pytest.raises(RecordingError, match="the edits sidecar of g.mcap, not a recording"):
        Recording(sidecar_path(rec))


def test_one_bad_file_in_a_multi_file_export_is_reported_and_skipped(rec, tmp_path, capsys):
    bad = tmp_path / "h.mcap"
    bad.write_bytes(rec.read_bytes()[:5000])  # truncated
    assert main(["export", str(rec), str(bad), "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "warning: skipped:" in err and "h.mcap" in err and "repair" in err
    assert set(pq.read_table(tmp_path / "o" / "demonstrations.parquet").column("source_file").to_pylist()) == {"g.mcap"}
    assert "Skipped (could not be exported)" in (tmp_path / "o" / "DATASET.md").read_text()
    assert main(["export", str(rec), str(bad), "--out", str(tmp_path / "s"), "--strict"]) == 1
    assert "h.mcap" in _err(capsys)
    assert not (tmp_path / "s" / "demonstrations.parquet").exists()


# -- damaged and foreign recordings --------------------------------------------------------
def test_flipped_bytes_in_a_chunk_fail_the_crc_in_info_and_export(rec, tmp_path, capsys):
    with Recording(rec) as r:
        chunk = r.summary.chunk_indexes[len(r.summary.chunk_indexes) // 2]
    data = bytearray(rec.read_bytes())
    at = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[at:at + 64] = bytes(b ^ 0xFF for b in data[at:at + 64])
    rec.write_bytes(bytes(data))
    assert main(["recordings", "info", str(rec)]) == 1
    err = _err(capsys)
    assert "damaged data" in err and "recordings repair" in err
    assert main(["export", str(rec), "--out", str(tmp_path / "o")]) == 1
    _err(capsys)


def _with_foreign_channel(path: Path) -> None:
    with SessionWriter(path) as w:
        w.add_metadata("exograsp.session", {"id": "f"})
        w.channel_id(topics.HAND_JOINT_STATES, codec.JOINT_STATE, codec.msgdef_text(codec.JOINT_STATE))
        sid = w._writer.register_schema(name="Note", encoding="jsonschema", data=b"{}")
        cid = w._writer.register_channel(topic="/notes", message_encoding="json", schema_id=sid)
        for k in range(10):
            t = 1_000_000_000 + k * 5_000_000
            w.write(topics.HAND_JOINT_STATES, codec.encode(codec.JOINT_STATE, codec.joint_state(
                topics.TOPICS[topics.HAND_JOINT_STATES].names, position=[0.01 * k] * 20)), t, t)
            w._writer.add_message(channel_id=cid, log_time=t, publish_time=t, data=b'{"note": 1}')


def test_a_foreign_channel_is_skipped_with_a_warning_and_kept_by_repair(tmp_path, capsys, caplog):
    path = tmp_path / "f.mcap"
    _with_foreign_channel(path)
    with Recording(path) as r:
        assert r.foreign_channels == {"/notes": "json / jsonschema"}
        assert list(r.channels) == [topics.HAND_JOINT_STATES]
        assert r.joint_states(topics.HAND_JOINT_STATES).position.shape == (10, 20)
    assert "'/notes' is json / jsonschema" in caplog.text
    assert main(["recordings", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/notes" in out and "skipped" in out and "data: 20 messages" in out
    assert main(["recordings", "repair", str(path), "--out", str(tmp_path / "r.mcap")]) == 0
    from mcap.reader import make_reader

    with open(tmp_path / "r.mcap", "rb") as f:
        notes = [m.data for _, ch, m in make_reader(f).iter_messages() if ch.topic == "/notes"]
    assert notes == [b'{"note": 1}'] * 10  # kept as it was
    with Recording(tmp_path / "r.mcap") as r:
        assert r.foreign_channels and r.message_counts[topics.HAND_JOINT_STATES] == 10


# -- edits -----------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, expected", [
    (["0", "--start", "5"], "must be after the start"),           # 5.000-1.500 s was stored inverted
    (["0", "--start", "nan"], "finite"),
    (["0", "--stop", "inf"], "finite"),
    (["0", "--start", "-1"], ">= 0 s"),
    (["0", "--stop", "9"], "outside the recording"),
    (["0", "--stop", "2.1"], "overlaps episode 1"),
    (["2", "--start", "0.2", "--stop", "0.9"], "overlaps episode 0"),
])
def test_bad_trims_are_refused_and_nothing_is_stored(rec, capsys, argv, expected):
    assert main(["recordings", "trim", str(rec), *argv]) == 1
    assert expected in _err(capsys)
    assert read_edits(rec) == []


def test_narrowing_then_widening_a_trim_brings_the_stable_mark_back_and_undo_goes_one_step(rec, capsys):
    def marks():
        with Recording(rec) as r:
            return len(r.episodes()[0].stable_ns)

    assert marks() == 2
    assert main(["recordings", "trim", str(rec), "0", "--start", "1.1"]) == 0
    assert marks() == 1
    assert main(["recordings", "trim", str(rec), "0", "--start", "0.6"]) == 0
    assert marks() == 2
    assert main(["recordings", "undo", str(rec)]) == 0
    assert marks() == 1
    assert main(["recordings", "undo", str(rec)]) == 0
    assert marks() == 2 and read_edits(rec) == []
    capsys.readouterr()
    assert main(["recordings", "undo", str(rec)]) == 1
    assert "no edits to undo" in _err(capsys)


@pytest.mark.parametrize("label, expected", [
    ("x" * 100_000, "at most 200"),
    ("tripod\nepisode 9  0.000 – 1.000 s  success", "non-printable character '\\n'"),
    ("\x1b[31mred", "non-printable"),
    ("lateral_pinch", "not a Feix grasp"),
])
def test_bad_labels_are_refused(rec, capsys, label, expected):
    assert main(["recordings", "label", str(rec), "0", label]) == 1
    assert expected in _err(capsys)
    assert read_edits(rec) == []


def test_outcome_and_discard_are_editable(rec, tmp_path, capsys):
    assert main(["recordings", "outcome", str(rec), "2", "success"]) == 0
    assert main(["recordings", "discard", str(rec), "0"]) == 0
    assert main(["recordings", "discard", str(rec), "1", "--keep"]) == 0
    assert main(["recordings", "label", str(rec), "2", "11"]) == 0
    with Recording(rec) as r:
        eps = r.episodes()
    assert [(e.outcome, e.discarded) for e in eps] == [("success", True), ("discarded", False), ("success", False)]
    assert eps[2].label == "feix_11_power_sphere"
    assert main(["recordings", "outcome", str(rec), "2", "sucess"]) == 1
    assert "valid: success" in _err(capsys)
    assert main(["export", str(rec), "--out", str(tmp_path / "o"), "--outcome", "success"]) == 0
    rows = pq.read_table(tmp_path / "o" / "demonstrations.parquet").to_pylist()
    assert sorted({r["episode"] for r in rows}) == [2]


# -- record and replay ------------------------------------------------------------------------
@pytest.mark.parametrize("extra, expected", [
    (["--session-id", "../../evil"], "never a path"),
    (["--session-id", "a/b"], "never a path"),
    (["--duration", "nan"], "--duration must be a finite"),
    (["--duration", "-1"], "--duration must be > 0"),
    (["--flush-period", "0"], "--flush-period must be > 0"),
])
def test_record_refuses_bad_options_before_writing_anything(tmp_path, capsys, extra, expected):
    out = tmp_path / "out"
    assert main(["record", "--out", str(out), *extra]) == 1
    assert expected in _err(capsys)
    assert not out.exists() and not (tmp_path.parent / "evil.mcap").exists()


def test_record_out_on_a_file_or_under_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["record", "--out", str(f), "--duration", "1"]) == 1
    assert "exists and is not a folder" in _err(capsys)
    assert main(["record", "--out", str(f / "sub"), "--duration", "1"]) == 1
    assert "cannot create the output folder" in _err(capsys)


def test_replay_without_a_display_says_so_at_once_and_save_unwritable_is_an_error(rec, tmp_path, capsys):
    with pytest.raises(RecordingError, match="no display.*--save OUT.rrd.*--serve"):
        check_display({})
    check_display({"DISPLAY": ":0"})
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run([sys.executable, "-m", "exograsp", "replay", str(rec)], capture_output=True, text=True,
                          timeout=60, env=env)
    assert proc.returncode == 1 and proc.stderr.startswith("error: no display"), proc.stderr
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["replay", str(rec), "--save", str(f / "x.rrd")]) == 1
    assert "cannot create the output folder" in _err(capsys)


def test_progress_bars_write_no_carriage_returns_when_stderr_is_not_a_terminal(rec, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "exograsp", "export", str(rec), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "\r" not in proc.stderr and "\r" not in proc.stdout
