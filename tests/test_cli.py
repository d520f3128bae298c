"""The ``exograsp`` command line: every command's ``--help``, clear errors for bad drivers
and options, and the public extension hooks of ``exograsp node`` (``exograsp.node_cli``)
with the real SimExo on a loopback Zenoh bus."""

from __future__ import annotations

import argparse
import json
import socket

import numpy as np
import pytest

from exograsp.cli import build_parser, main
from hardware import uhex
from exograsp import node_cli
from teleop.bus import codec, topics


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


def test_device_node_help_shows_every_extension(capsys):
    for path, flags in ((["node", "exo"], ["--program", "--seed", "--no-passivity", "--passivity-max-damping"]),
                        (["node", "hand"], ["--object", "--grasp-approach", "--option"]),
                        (["session"], ["--lockstep", "--no-passivity", "--seed", "--connect"])):
        with pytest.raises(SystemExit):
            main([*path, "--help"])
        out = capsys.readouterr().out
        missing = [f for f in flags if f not in out]
        assert not missing, (path, missing)


def test_unknown_driver_lists_the_valid_names(capsys):
    rc = main(["node", "exo", "--driver", "nosuch", "--duration", "0.1", "--listen", _free_endpoint()])
    err = capsys.readouterr().err
    assert rc == 2 and "no exo driver named 'nosuch'; valid names: sim" in err and "Traceback" not in err
    # the help names them as well
    with pytest.raises(SystemExit):
        main(["node", "hand", "--help"])
    assert "valid: sim" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["exo", "--driver", "sim", "--seed", "3"], "--seed 3 needs --driver sim and --program NAME"),
    (["exo", "--driver", "sim", "--passivity-max-damping", "0.1,x"], "could not convert"),
    (["hand", "--driver", "nosuch", "--grasp-approach", "0.5"], "--grasp-approach needs --driver sim"),
])
def test_bad_extension_options_are_one_clear_line(argv, message, capsys):
    rc = main(["node", *argv, "--duration", "0.1", "--listen", _free_endpoint()])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err, err


def test_register_is_idempotent_and_adds_node_commands():
    parser = argparse.ArgumentParser(prog="x")
    sub = parser.add_subparsers(dest="command")
    group = node_cli.register(sub)
    assert node_cli.register(sub) is group and set(group.devices) == {"hand", "exo"}
    ran = []
    group.add_node_command("probe", "a probe node", lambda p: p.add_argument("--level", type=int, default=1),
                           lambda args: ran.append((args.level, args.duration, args.connect)) or 7)
    args = parser.parse_args(["node", "probe", "--level", "3", "--duration", "2", "--connect", "tcp/1.2.3.4:5"])
    assert args.func(args) == 7 and ran == [(3, 2.0, ["tcp/1.2.3.4:5"])]
    with pytest.raises(KeyError, match="device nodes: hand, exo"):
        group.device("probe")


class _CountingPort:
    """A port controller that halves the commanded torque and counts its calls."""

    def __init__(self) -> None:
        self.calls = 0

    def filter(self, motor_velocity_rad_s, torque_nm, dt_s):
        assert motor_velocity_rad_s.shape == (5,) and dt_s == pytest.approx(1e-3)
        self.calls += 1
        return 0.5 * np.asarray(torque_nm)


def test_device_node_hooks_build_and_run_the_real_sim_exo(capsys):
    """An extension's hooks change the driver's arguments, give ExoNode its port
    controller, run every cycle and add to the final JSON line."""
    parser = argparse.ArgumentParser(prog="x")
    group = node_cli.register(parser.add_subparsers(dest="command"))
    seen: dict = {"cycles": 0, "applied": []}
    port = _CountingPort()

    def setup(args):
        seen["args"] = args.driver

        def driver_kwargs(kwargs, clock):
            seen["kwargs"] = sorted(kwargs)
            return {**kwargs, "program": "power_sphere"}

        def on_cycle(node, bus, clock):
            seen["driver"] = node.driver
            pub = bus.publisher(topics.EXO_MOTOR_COMMANDS)

            def each(k: int) -> None:  # a 100 Hz teleop on the same bus
                seen["cycles"] += 1
                seen["applied"].append(node.last_torque_nm.copy())
                if k % 10 == 0:
                    msg = codec.joint_state(uhex.ACTUATOR_FULL_NAMES, effort=[0.1] * 5, stamp_s=clock.now_s())
                    pub.put(codec.encode(codec.JOINT_STATE, msg))

            return each

        return node_cli.NodeHooks(driver_kwargs=driver_kwargs, port_controller=lambda bus, clock, config: port,
                                  on_cycle=on_cycle, summary=lambda node: {"port_calls": port.calls})

    group.device("exo").add_hooks(setup)
    group.device("exo").add_hooks(lambda args: None)  # an extension that does nothing this run
    args = parser.parse_args(["node", "exo", "--driver", "sim", "--duration", "0.4", "--listen", _free_endpoint()])
    assert args.func(args) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert lines[0] == {"node": "exo", "event": "ready"}
    summary = lines[-1]
    assert summary["event"] == "stopped" and summary["driver"] == "sim" and summary["driver_state"] == "disconnected"
    assert seen["args"] == "sim" and seen["kwargs"] == ["clock"]
    assert seen["driver"].operator.program.name == "power_sphere"  # the hook's program reached SimExo
    cycles = summary["rate"]["cycles"]
    assert cycles > 100 and seen["cycles"] == cycles
    assert summary["port_calls"] == port.calls > 0  # every fresh command went through the port
    assert summary["counters"]["commands_received"] > 10
    applied = np.array(seen["applied"])
    assert np.isclose(applied, 0.05).all(axis=1).sum() > 100  # 0.1 N m commanded, halved by the port


def test_two_port_controllers_are_refused(capsys):
    parser = build_parser()  # exograsp.teleop_cli already gives node exo the passivity port
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # the root's (test only)
    node_cli.register(sub).device("exo").add_hooks(
        lambda args: node_cli.NodeHooks(port_controller=lambda bus, clock, config: _CountingPort()))
    args = parser.parse_args(["node", "exo", "--driver", "sim", "--duration", "0.1"])
    assert args.func(args) == 2
    assert "2 port controllers for node exo" in capsys.readouterr().err


def test_seeded_exo_hooks_offset_the_program_seed():
    from hardware.clock import SimClock
    from sim_backend.postures.loader import load_program

    from exograsp import sim_scenario

    clock = SimClock()
    hooks = sim_scenario.seeded_exo_hooks("power_sphere", 3)
    kw = hooks.driver_kwargs({"program": "power_sphere", "clock": clock}, clock)
    assert set(kw) == {"operator", "clock"}
    assert kw["operator"].program.seed == load_program("power_sphere").seed + 3


def test_grasp_approach_hooks_lower_the_real_sim_wrist_and_keep_driver_options():
    """``node hand --grasp-approach``'s hooks: the SimHand starts with its wrist above the
    object and reaches the grasp pose; options given with ``--option`` (its config) stay."""
    from dataclasses import replace

    from hardware.clock import SimClock
    from sim_backend.sim_hand import SimHand, SimHandConfig
    from teleop.bus import LocalBus
    from teleop.nodes import HandNode, HandNodeConfig
    from teleop.runner import run_lockstep

    from exograsp import sim_scenario

    clock, bus = SimClock(), LocalBus()
    hooks = sim_scenario.approach_node_hooks("sphere", 0.3)
    base = replace(SimHandConfig(), kp_a_per_rad=tuple(0.9 * k for k in SimHandConfig().kp_a_per_rad))
    kw = hooks.driver_kwargs({"config": base, "clock": clock}, clock)
    assert kw["config"].kp_a_per_rad == base.kp_a_per_rad and kw["obj"].name  # the SimObject, not a name
    node = HandNode(SimHand(**kw), bus, clock, HandNodeConfig())
    try:
        approach = hooks.on_cycle(node, bus, clock)
        start_pos, _ = node.driver.wrist_pose()
        np.testing.assert_allclose(start_pos, approach.above_pos_m, atol=1e-3)
        assert approach.above_pos_m[2] - approach.grasp_pos_m[2] == pytest.approx(0.08)
        run_lockstep([node], clock, 0.7, on_cycle=approach)  # the descent starts at 0.2 s
        end_pos, _ = node.driver.wrist_pose()
        assert approach.done
        np.testing.assert_allclose(end_pos, approach.grasp_pos_m, atol=2e-3)
    finally:
        node.close()
        bus.close()
