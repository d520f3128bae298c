"""Bad session and node inputs of issue 14: one ``error:`` line, a non-zero exit, before any
process starts, calibration runs or a file is written."""

from __future__ import annotations

import subprocess
import sys

import pytest

from exograsp.cli import main


@pytest.mark.parametrize("argv, expected", [
    (["--object", "cube"], "unknown object 'cube'"),
    (["--object", "missing.stl"], "does not exist"),
    (["--program", "x"], "scenario.program"),
    (["--exo", "can"], "exo.driver"),
    (["--duration", "inf"], "session.duration_s"),
    (["--duration", "nan"], "session.duration_s"),
    (["--set", "exo.rate_hz=0"], "exo.rate_hz: expected a value > 0"),
    (["--set", "session.duration_s=\"ten\""], "session.duration_s: expected a number"),
    (["--set", "scenario.object.name=5"], "scenario.object.name: expected a string"),
    (["--set", "secnario.program=\"x\""], "secnario: unknown key"),
])
def test_bad_session_inputs_are_one_error_line_and_nothing_is_written(tmp_path, capsys, argv, expected):
    out = tmp_path / "sessions"
    assert main(["session", "--lockstep", "--out", str(out), *argv]) != 0
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and expected in err and "\n" not in err, err
    assert not list(out.glob("*.mcap")) and not list(out.glob("**/*.toml"))


def test_a_garbage_mesh_is_a_clear_session_error(tmp_path, capsys):
    mesh = tmp_path / "junk.stl"
    mesh.write_bytes(b"\0" * 80 + (10**6).to_bytes(4, "little") + b"\0" * 50)
    assert main(["session", "--lockstep", "--out", str(tmp_path / "s"), "--object", str(mesh)]) != 0
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "declares 1000000 triangles" in err


def test_a_secured_real_time_session_says_how_to_run_it(tmp_path, capsys):
    assert main(["session", "--out", str(tmp_path / "s"), "--set", f"bus.secure=\"{tmp_path}\""]) == 1
    err = capsys.readouterr().err
    assert "only the teleop identity (the router) may publish" in err and "--ack hand,exo,recorder" in err, err


@pytest.mark.parametrize("argv, expected", [
    (["--rate-hz", "0"], "hand.rate_hz: expected a value > 0"),
    (["--duration", "-1"], "--duration: must be a finite number of seconds > 0"),
    (["--duration", "nan"], "--duration: must be a finite number of seconds > 0"),
])
def test_bad_node_options_are_refused_before_the_node_runs(argv, expected):
    proc = subprocess.run([sys.executable, "-m", "exograsp", "node", "hand", *argv], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode != 0 and expected in proc.stderr, proc.stderr
    assert '"ready"' not in proc.stdout and "NaN" not in proc.stdout
