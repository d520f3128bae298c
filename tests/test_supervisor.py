"""Node processes that die mid-session are restarted within a budget and rejoin
(``exograsp.supervisor``): unit level with real short-lived processes, and a real-time
session whose exo process is killed with SIGKILL."""

from __future__ import annotations

import io
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from exograsp.processes import Child
from exograsp.supervisor import Supervisor
from teleop.bus import LocalBus, codec, topics
from teleop.bus.handshake import ReadyBoard


class _Session:
    """What a supervisor needs of a session: children, respawn, the rejoin command."""

    def __init__(self, log_dir: Path, argv: list[str]) -> None:
        self.log_dir, self.argv = log_dir, argv
        self.children = {"hand": Child("hand", argv, log_dir), "recorder": Child("recorder", argv, log_dir)}
        self.respawned: list[str] = []

    def respawn(self, name: str) -> Child:
        self.respawned.append(name)
        self.children[name] = Child(name, self.argv, self.log_dir)
        return self.children[name]

    def rejoin_command(self, name: str) -> str:
        return f"exograsp node {name} --spec X --connect tcp/127.0.0.1:1"


def _until(pred, timeout_s: float = 10.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and not pred():
        time.sleep(0.02)
    return pred()


def test_a_dead_node_is_restarted_up_to_the_budget_and_each_death_and_return_is_an_event(tmp_path):
    bus = LocalBus()
    events: list[dict] = []
    bus.subscribe(topics.EVENTS, lambda k, p: events.append(codec.json_from_payload(p)))
    acks: list[dict] = []
    bus.subscribe(topics.CONTROL, lambda k, p: acks.append(codec.json_from_payload(p)))
    ready = ReadyBoard(bus)
    session = _Session(tmp_path, [sys.executable, "-c", "import sys; sys.exit(3)"])
    out = io.StringIO()
    sup = Supervisor(session, bus, ready, max_restarts=2, status_stream=out)
    for _ in range(3):  # each process exits at once: down, restarted, down, ...
        assert _until(lambda: not any(c.alive() for c in session.children.values()))
        sup.check(1.0)
    assert session.respawned == ["hand", "hand"]  # the budget: 2 restarts, then it stays down
    assert sup.died == {"hand": 3, "recorder": 3}
    assert sup.summary()["hand"] == {"deaths": [3, 3, 3], "restarts": 2, "down": True}
    assert sup.summary()["recorder"]["restarts"] == 0  # never restarted, only reported
    downs = [e for e in events if e["kind"] == "node_down"]
    assert [(e["node"], e["restarting"]) for e in downs] == [("hand", True), ("recorder", False), ("hand", True),
                                                             ("hand", False)]
    assert all(e["exit_code"] == 3 and e["source"] == "session" for e in downs)
    assert "start it again with 'exograsp node hand --spec X --connect" in out.getvalue()
    # the user starts it by hand: its READY makes it rejoin (acknowledged, one node_up event)
    bus.publisher(topics.READY).put(codec.json_payload({"node": "hand", "event": "ready"}))
    sup.check(2.0)
    assert {"ack": ["hand"]} in acks
    [up] = [e for e in events if e["kind"] == "node_up"]
    assert up["node"] == "hand" and up["restart"] == 2 and up["down_s"] >= 0
    assert sup.summary()["hand"]["down"] is False
    for child in session.children.values():
        child.stop()


class _SharedSession(_Session):
    """The exo's process runs the teleop node too (``process.teleop_in``)."""

    def __init__(self, log_dir: Path, argv: list[str]) -> None:
        super().__init__(log_dir, argv)
        self.children = {"exo": Child("exo", argv, log_dir)}

    def hosted(self, child: str) -> list[str]:
        return [child, "teleop"] if child == "exo" else [child]


def test_a_process_running_two_nodes_is_back_only_when_both_are_and_both_are_acknowledged(tmp_path):
    bus = LocalBus()
    acks: list[dict] = []
    bus.subscribe(topics.CONTROL, lambda k, p: acks.append(codec.json_from_payload(p)))
    ready = ReadyBoard(bus)
    session = _SharedSession(tmp_path, [sys.executable, "-c", "import sys; sys.exit(3)"])
    sup = Supervisor(session, bus, ready, max_restarts=1)
    announce = bus.publisher(topics.READY)
    for name in ("exo", "teleop"):  # both were up before the process died
        announce.put(codec.json_payload({"node": name, "event": "ready"}))
    assert _until(lambda: not session.children["exo"].alive())
    sup.check(1.0)
    assert session.respawned == ["exo"] and "exo" not in ready.ready and "teleop" not in ready.ready
    announce.put(codec.json_payload({"node": "exo", "event": "ready"}))
    sup.check(2.0)
    assert sup.summary()["exo"]["down"] is True and not acks  # the teleop node is not back yet
    announce.put(codec.json_payload({"node": "teleop", "event": "ready"}))
    sup.check(3.0)
    assert sup.summary()["exo"]["down"] is False and {"ack": ["exo", "teleop"]} in acks
    for child in session.children.values():
        child.stop()


def test_max_restarts_must_be_a_count(tmp_path, capsys):
    from exograsp.cli import main

    assert main(["session", "--lockstep", "--out", str(tmp_path), "--set", "process.max_restarts=-1"]) != 0
    assert "process.max_restarts must be an integer >= 0" in capsys.readouterr().err


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory):
    from exograsp.operator_calibration import save_calibration
    from exograsp.paths import calibration_path
    from exograsp.sim_scenario import virtual_calibration
    from exograsp.spec_io import load_spec

    d = tmp_path_factory.mktemp("calibration")
    c = load_spec(values={"operator.calibration_dir": str(d)})
    save_calibration(calibration_path(c), *virtual_calibration(c))
    return d


@pytest.mark.slow
def test_a_killed_exo_process_is_restarted_and_the_session_and_its_recording_go_on(tmp_path, calibration_dir):
    from exograsp.session import RealtimeSession
    from exograsp.spec_io import load_spec
    from recordings.mcap_writer import GAPS_METADATA
    from recordings.reader import Recording
    from recordings.recorder import new_session_id

    # the teleop node in a process of its own, so that its watchdog can be seen going stale
    spec = load_spec(values={"operator.calibration_dir": str(calibration_dir), "session.duration_s": 16.0,
                             "scenario.object.name": "glass", "process.teleop_in": "own"})
    out = io.StringIO()
    session = RealtimeSession(spec, out_dir=tmp_path, session_id=new_session_id(), status_stream=out)
    killed: dict = {}

    def on_tick(t_s, s) -> None:
        if t_s >= 3.0 and not killed:
            killed["t"] = time.perf_counter()  # the nodes' clock (CLOCK_MONOTONIC)
            killed["pid"] = s.children["exo"].proc.pid
            os.kill(killed["pid"], signal.SIGKILL)

    result = session.run(on_tick=on_tick)
    t_kill = killed["t"]
    text = out.getvalue()
    assert result.restarts == {"exo": {"deaths": [-signal.SIGKILL], "restarts": 1, "down": False}}, text[-3000:]
    assert "exo node exited (code -9)" in text and "restarting it (1 of 3)" in text and "exo node is back" in text
    assert (tmp_path / "logs").exists() or session.paths.logs.exists()
    assert (session.paths.logs / "exo.1.log").exists()  # the dead process's log is kept
    [down] = [e for e in result.events if e.get("kind") == "node_down"]
    [up] = [e for e in result.events if e.get("kind") == "node_up"]
    assert down["node"] == up["node"] == "exo" and down["restarting"]
    t_up = up["stamp_s"]
    assert t_kill < down["stamp_s"] < t_up < t_kill + 12.0

    # the teleop node's exo watchdog goes stale (the hand holds), then fresh again
    stale = [s for s in result.statuses if t_kill + spec.teleop.exo_timeout_s + 0.3 < s["stamp_s"] < t_up - 0.2]
    assert stale and all(s["watchdogs"]["exo"]["expired"] and s["hand_command"] == "held" for s in stale)
    later = [s for s in result.statuses if s["stamp_s"] > t_up + 1.0]
    # (not the very last status: at shutdown the exo may stop before the teleop node's last one)
    back = [s for s in later if not s["watchdogs"]["exo"]["expired"] and s["feedback"] == "on"]
    assert len(back) >= 0.5 * len(later) > 0, later[-3:]
    assert result.summaries["exo"]["counters"]["cycles"] > 1000  # the new process ran to the end
    assert result.summaries["teleop"]["rate"]["cycles"] > 0

    with Recording(result.recording) as rec:
        exo = rec.joint_states(topics.EXO_JOINT_STATES)
        cmd = rec.joint_states(topics.HAND_COMMANDS)
        gaps = rec.metadata_values(GAPS_METADATA)
        recorded = [e for e in rec.events() if e.get("kind") in ("node_down", "node_up")]
    stamps = exo.stamp_s  # the exo node's own clock (the recorder's receive times lag on a loaded machine)
    before = stamps[stamps < t_kill]
    assert before.size > 200 * 2.0  # ~200 Hz from the start to the kill: nothing before the fault is lost
    assert t_kill - before.max() < 0.25, t_kill - before.max()
    assert np.sum(stamps > t_up) > 200 * 2.0  # and it records again after the return
    # the silence is stored as a gap (receive times): it starts after the last sample before the
    # kill arrived and ends once the new process publishes
    assert any(a * 1e-9 < t_up and b * 1e-9 > t_kill + 0.5 and (b - a) * 1e-9 > 0.5
               for a, b in gaps[topics.EXO_JOINT_STATES]), (gaps, t_kill, t_up)
    assert [e["kind"] for e in recorded] == ["node_down", "node_up"]
    held = cmd.position[(cmd.stamp_s > t_kill + spec.teleop.exo_timeout_s + 0.3) & (cmd.stamp_s < t_up - 0.2)]
    assert held.shape[0] > 20
    np.testing.assert_allclose(held, np.broadcast_to(held[0], held.shape))


@pytest.mark.slow
def test_node_teleop_ack_names_what_it_waited_for(tmp_path):
    """``node teleop --ack``: only hand, exo, recorder; no READY within the timeout is one error line."""
    import subprocess

    from exograsp.operator_calibration import save_calibration
    from exograsp.paths import calibration_path
    from exograsp.sim_scenario import virtual_calibration
    from exograsp.spec_io import load_spec

    spec = load_spec(values={"operator.calibration_dir": str(tmp_path)})
    save_calibration(calibration_path(spec), *virtual_calibration(spec))
    base = [sys.executable, "-m", "exograsp", "node", "teleop", "--listen", "tcp/127.0.0.1:0",
            "--set", f'operator.calibration_dir="{tmp_path}"', "--set", "process.ready_timeout_s=1.0"]
    bad = subprocess.run([*base, "--ack", "hand,teleop"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "expected names among hand,exo,recorder" in bad.stderr
    t0 = time.monotonic()
    late = subprocess.run([*base, "--ack", "hand,recorder"], capture_output=True, text=True, timeout=120)
    assert late.returncode == 2, late.stderr[-2000:]
    [line] = [ln for ln in late.stderr.splitlines() if "error:" in ln]
    assert "--ack: no READY from hand, recorder" in line and "ready_timeout_s = 1 s" in line, line
    assert '"ready"' not in late.stdout  # its loop never started
    assert time.monotonic() - t0 < 60


def test_the_session_summary_says_what_was_restarted(capsys):
    from exograsp.summary import print_summary

    print_summary({"mode": "realtime", "died": {"exo": -9},
                   "restarts": {"exo": {"deaths": [-9], "restarts": 1, "down": False},
                                "hand": {"deaths": [1, 1, 1, 1], "restarts": 3, "down": True}}}, False)
    out = capsys.readouterr().out
    assert "exo: died 1 x, restarted 1 x, up at the end" in out
    assert "hand: died 4 x, restarted 3 x, still down at the end" in out
