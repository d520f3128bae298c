"""The ``exograsp`` command line: every command's ``--help``, clear errors for bad drivers
and options, and the public extension hooks of ``exograsp node`` (``exograsp.node_cli``)
with the real SimExo on a loopback Zenoh bus."""

from __future__ import annotations

import argparse
import socket

import pytest

from exograsp.cli import build_parser, main


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _command_paths(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """Every command path below ``parser`` (argparse has no public way to list sub-commands,
    so this test walks its actions)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from _command_paths(sub, (*prefix, name))


COMMANDS = sorted(set(_command_paths(build_parser())))


def test_the_command_tree_has_the_expected_commands():
    names = {" ".join(p) for p in COMMANDS}
    assert {"node", "node hand", "node exo", "node teleop", "session"} <= names, names
    assert len(COMMANDS) >= 8


def test_root_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0
    for name in {p[0] for p in COMMANDS}:
        assert name in out


@pytest.mark.parametrize("path", COMMANDS, ids=[" ".join(p) for p in COMMANDS])
def test_every_command_has_a_help(path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*path, "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0
    assert out.startswith(f"usage: exograsp {' '.join(path)}") and len(out.splitlines()) >= 4, out


def test_node_and_session_help_show_the_spec_options_and_shorthands(capsys):
    for path, flags in ((["node", "exo"], ["--spec", "--set", "--program", "--seed", "--no-passivity", "--driver"]),
                        (["node", "hand"], ["--spec", "--set", "--object", "--driver", "--connect"]),
                        (["node", "teleop"], ["--spec", "--set", "--feedback-gain"]),
                        (["session"], ["--config", "--set", "--lockstep", "--no-passivity", "--seed", "--connect"]),
                        (["spec", "show"], ["--config", "--set"])):
        with pytest.raises(SystemExit):
            main([*path, "--help"])
        out = capsys.readouterr().out
        missing = [f for f in flags if f not in out]
        assert not missing, (path, missing)
        assert "import" not in out and "teleop_cli" not in out  # no developer notes in a user's help


def test_unknown_driver_lists_the_valid_names(capsys):
    rc = main(["node", "exo", "--driver", "nosuch", "--duration", "0.1", "--listen", _free_endpoint()])
    err = capsys.readouterr().err
    assert rc == 2 and "exo.driver: no exo driver named 'nosuch'; valid names: sim" in err and "Traceback" not in err
    # the help names them as well
    with pytest.raises(SystemExit):
        main(["node", "hand", "--help"])
    assert "registered driver name: sim" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["exo", "--set", "teleop.passivity.port_mass_nm_s_rad=[0.1, \"x\"]"],
     "teleop.passivity.port_mass_nm_s_rad: expected a number"),
    (["exo", "--set", "exo.options.colour=1"], "exo.options.colour: unknown key; valid keys of [exo.options]: physics_dt_s"),
    (["exo", "--set", "exo.options.program=\"power_sphere\""], "the session's program is scenario.program"),
    (["teleop", "--set", "teleop.rate_hz=nan"], "teleop.rate_hz: expected a finite number, got nan"),
    (["teleop", "--set", "novalue"], "KEY=VALUE"),
    (["hand", "--spec", "/nonexistent.toml"], "cannot read it as TOML"),
])
def test_bad_spec_options_are_one_clear_line(argv, message, capsys):
    rc = main(["node", *argv, "--duration", "0.1", "--listen", _free_endpoint()])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err, err


def test_spec_show_prints_the_effective_spec_and_check_validates_it(tmp_path, capsys):
    import tomllib

    assert main(["spec", "show", "--set", "teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]",
                 "--set", "scenario.object.name=sphere"]) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)
    assert data["teleop"]["force_reflection"]["gain"] == [0.0, 0.3, 0.3, 0.3, 0.3]
    assert data["scenario"]["program"] == "power_sphere"  # filled in for the sphere
    assert data["hand"]["options"]["scene"]["table_top_z_m"] == 0.4  # the sim driver's own options
    path = tmp_path / "s.toml"
    path.write_text(text)
    assert main(["spec", "check", str(path)]) == 0 and f"ok: {path}" in capsys.readouterr().out
    path.write_text(text.replace("[teleop]\nrate_hz = 100.0", "[teleop]\nrate_hz = -3.0"))
    assert main(["spec", "check", str(path)]) == 1
    assert "teleop.rate_hz: expected a value > 0, got -3.0" in capsys.readouterr().err
