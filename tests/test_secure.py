"""Secured deployments (exograsp.secure): files, and real Zenoh sessions on loopback."""

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from exograsp import secure
from exograsp.cli import main
from hardware import svh, uhex
from teleop.bus import codec, topics
from teleop.bus import BusConfig, ZenohBus, add_bus_arguments, bus_config_from_args
from teleop.errors import BusError

zenoh = pytest.importorskip("zenoh")


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def test_init_writes_one_loadable_private_config_per_identity(tmp_path, capsys):
    d = tmp_path / "deploy"
    assert main(["secure", "init", str(d), "--listen", "tcp/127.0.0.1:7999"]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(os.path.basename(p) for p in printed) == sorted(
        [f"{w}.json5" for w in secure.IDENTITIES] + ["users.txt"])
    passwords = {}
    for who in secure.IDENTITIES:
        path = d / f"{who}.json5"
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        zenoh.Config.from_file(str(path))  # any Zenoh client loads it as it is
        conf = json.loads(path.read_text().split("\n", 1)[1])
        assert conf["mode"] == ("router" if who == "teleop" else "client")
        assert conf["access_control"]["enabled"] and conf["access_control"]["default_permission"] == "deny"
        assert conf["scouting"]["multicast"]["enabled"] is False
        passwords[who] = conf["transport"]["auth"]["usrpwd"]["password"]
        if who != "teleop":
            assert conf["connect"]["endpoints"] == ["tcp/127.0.0.1:7999"] and conf["listen"]["endpoints"] == []
            assert "dictionary_file" not in conf["transport"]["auth"]["usrpwd"]  # clients hold only their own
    assert len(set(passwords.values())) == 5 and min(len(p) for p in passwords.values()) >= 32
    users = (d / "users.txt").read_text().split()
    assert sorted(users) == sorted(f"{w}:{passwords[w]}" for w in secure.CLIENTS)
    # nobody but teleop may put the command topics into the router
    acl = secure.router_acl()
    for rule in acl["rules"]:
        if "put" in rule["messages"] and "ingress" in rule["flows"]:
            assert not set(rule["key_exprs"]) & set(secure.COMMAND_KEYS), rule
    # an existing deployment is never overwritten silently
    assert main(["secure", "init", str(d)]) == 1
    assert "already holds" in capsys.readouterr().err
    assert (d / "hand.json5").read_text().count(passwords["hand"]) == 1
    assert main(["secure", "init", str(d), "--force"]) == 0
    assert passwords["hand"] not in (d / "hand.json5").read_text()


def test_init_refuses_bad_endpoints_and_unwritable_dirs(tmp_path, capsys):
    assert main(["secure", "init", str(tmp_path / "a"), "--listen", "127.0.0.1:7447"]) == 1
    assert "protocol/host:port" in capsys.readouterr().err
    assert main(["secure", "init", str(tmp_path / "b"), "--listen", "tcp/0.0.0.0:7447"]) == 1
    assert "--connect" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["secure", "init", str(f)]) == 1
    assert "not a folder" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_secure_option_picks_the_identity_file_and_names_a_missing_one(tmp_path):
    import argparse

    secure.init(tmp_path, [_free_endpoint()])
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    c = bus_config_from_args(p.parse_args(["--secure", str(tmp_path)]), identity="hand")
    assert c.secure_file() == tmp_path / "hand.json5"
    with pytest.raises(BusError, match="no hand.json5 there; create the deployment with 'exograsp secure init"):
        bus_config_from_args(p.parse_args(["--secure", str(tmp_path / "none")]), identity="hand")
    assert bus_config_from_args(p.parse_args([])) == BusConfig()  # the embedded default is unchanged
    with pytest.raises(BusError, match="router, the teleop node"):  # a client without its router
        ZenohBus(BusConfig(secure=str(tmp_path), identity="monitor"))


def _session(path: str):
    return zenoh.open(zenoh.Config.from_file(path))


def _start(*args: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", "node", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()
    if '"ready"' not in line:
        proc.kill()
        raise AssertionError(f"node did not start: {line!r} {proc.stderr.read()}")
    return proc


def _stop(proc: subprocess.Popen) -> dict:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _wait(pred, timeout_s=20.0) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and not pred():
        time.sleep(0.05)
    return pred()


def _cmd(field: str, names, values) -> bytes:
    kw = {"position": values} if field == "position" else {"effort": values}
    return codec.encode(codec.JOINT_STATE, codec.joint_state(names, **kw))


@pytest.mark.slow
def test_only_the_teleop_identity_moves_the_hand_and_the_exo(tmp_path):
    endpoint = _free_endpoint()
    secure.init(tmp_path, [endpoint])
    router = _session(str(tmp_path / "teleop.json5"))  # the teleop identity: the deployment's router
    nodes = []
    sessions = [router]
    acking = threading.Event()

    def ack() -> None:  # the nodes start once acknowledged on CONTROL: only teleop may
        while not acking.wait(0.1):
            router.put(topics.CONTROL, codec.json_payload({"ack": ["hand", "exo"]}))

    threading.Thread(target=ack, daemon=True).start()
    try:
        nodes.append(_start("hand", "--driver", "sim", "--set", "scenario.wrist_approach=false", "--secure", str(tmp_path)))
        nodes.append(_start("exo", "--driver", "sim", "--no-passivity", "--secure", str(tmp_path)))
        monitor = _session(str(tmp_path / "monitor.json5"))
        sessions.append(monitor)
        seen: dict[str, list] = {}

        def on_sample(sample):
            key = str(sample.key_expr)
            if topics.TOPICS.get(key) and topics.TOPICS[key].msg_type == codec.JOINT_STATE:
                seen.setdefault(key, []).append(codec.decode(codec.JOINT_STATE, sample.payload.to_bytes()))

        monitor.declare_subscriber("exograsp/**", on_sample)
        states = (topics.HAND_JOINT_STATES, topics.HAND_CHANNEL_STATES, topics.EXO_JOINT_STATES,
                  topics.EXO_MOTOR_STATES)
        assert _wait(lambda: all(len(seen.get(k, ())) > 20 for k in states)), {k: len(v) for k, v in seen.items()}

        anonymous_conf = zenoh.Config()
        anonymous_conf.insert_json5("mode", '"client"')
        anonymous_conf.insert_json5("scouting/multicast/enabled", "false")
        anonymous_conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        with pytest.raises(zenoh.ZError):  # no credentials: no link at all
            zenoh.open(anonymous_conf)
        wrong = json.loads((tmp_path / "monitor.json5").read_text().split("\n", 1)[1])
        wrong["transport"]["auth"]["usrpwd"]["user"] = "teleop"  # the monitor's password, teleop's name
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh.Config.from_json5(json.dumps(wrong)))

        target = [0.6, 0.4, 0.6, 0.4, 0.6, 0.4, 0.5, 0.5, 0.2]
        start = np.array(seen[topics.HAND_CHANNEL_STATES][-1].position)
        for _ in range(50):  # the monitor identity tries to drive both devices
            monitor.put(topics.HAND_COMMANDS, _cmd("position", svh.CHANNEL_FULL_NAMES, target))
            monitor.put(topics.EXO_MOTOR_COMMANDS, _cmd("effort", uhex.ACTUATOR_FULL_NAMES, [1000.0] * 5))
            time.sleep(0.01)
        time.sleep(0.5)
        hand_now = np.array(seen[topics.HAND_CHANNEL_STATES][-1].position)
        assert np.max(np.abs(hand_now - start)) < 0.02, hand_now - start
        assert max(abs(e) for m in seen[topics.EXO_MOTOR_STATES][-50:] for e in m.effort) < 1e-9

        n_teleop = 60
        for _ in range(n_teleop):  # the teleop identity does move them
            router.put(topics.HAND_COMMANDS, _cmd("position", svh.CHANNEL_FULL_NAMES, target))
            router.put(topics.EXO_MOTOR_COMMANDS, _cmd("effort", uhex.ACTUATOR_FULL_NAMES, [0.05] * 5))
            time.sleep(0.01)
        def moved() -> bool:  # unblocked channels reach the target (the scene's object may stop two)
            q = np.array(seen[topics.HAND_CHANNEL_STATES][-1].position)
            return np.sum(np.abs(q - target) < 0.05) >= 6 and np.max(q - start) > 0.4

        assert _wait(moved, 10.0), (np.round(seen[topics.HAND_CHANNEL_STATES][-1].position, 3), start)
        assert any(abs(e) > 0.01 for m in seen[topics.EXO_MOTOR_STATES][-100:] for e in m.effort)
        hand, exo = (_stop(p) for p in nodes)
    finally:
        acking.set()
        for p in nodes:
            if p.poll() is None:
                p.kill()
        for s in sessions:
            s.close()
    # none of the monitor's 50 counted; the teleop identity's 60 arrive (command topics drop
    # under congestion, so a loaded machine may lose one or two on the way)
    for node in (hand, exo):
        assert n_teleop - 2 <= node["counters"]["commands_received"] <= n_teleop, node["counters"]
