"""``exograsp topic``: list, echo, hz and pub on a real loopback Zenoh bus."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

from exograsp.cli import main
from teleop.bus import BusConfig, ZenohBus, codec
from teleop.bus import topics as T
from tests.test_recorder import free_port


def test_list_shows_every_topic_with_units(capsys):
    assert main(["topic", "list"]) == 0
    out = capsys.readouterr().out
    for key in T.TOPICS:
        assert key in out
    assert "effort: A" in out and "200 Hz" in out


def test_echo_prints_what_pub_sent_and_hz_measures_a_100_hz_stream(tmp_path):
    port = free_port()
    listen = f"tcp/127.0.0.1:{port}"
    echo = subprocess.Popen([sys.executable, "-m", "exograsp", "topic", "echo", "hand/commands", "--count", "1",
                             "--duration", "60", "--listen", listen], stdout=subprocess.PIPE, text=True)
    time.sleep(3.0)
    names = ["Right_Hand_Pinky", "Right_Hand_Ring_Finger"]
    pub = subprocess.run([sys.executable, "-m", "exograsp", "topic", "pub", "hand/commands",
                          json.dumps({"name": names, "position": [0.25, -0.5]}), "--connect", listen, "--wait", "2"],
                         capture_output=True, text=True, timeout=60)
    assert pub.returncode == 0, pub.stderr
    out, _ = echo.communicate(timeout=60)
    line = json.loads(out.strip().splitlines()[-1])
    assert line["position [rad]"] == {"Right_Hand_Pinky": 0.25, "Right_Hand_Ring_Finger": -0.5}

    port = free_port()
    stop = threading.Event()
    with ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",))) as bus:
        p = bus.publisher(T.HAND_COMMANDS)

        def publish():
            t0 = time.monotonic()
            i = 0
            while not stop.is_set():
                p.put(codec.encode(codec.JOINT_STATE, codec.joint_state([], [0.0] * 9)))
                i += 1
                time.sleep(max(0.0, t0 + i * 0.01 - time.monotonic()))

        th = threading.Thread(target=publish)
        th.start()
        try:
            hz = subprocess.run([sys.executable, "-m", "exograsp", "topic", "hz", "hand/commands", "--duration", "3",
                                 "--connect", f"tcp/127.0.0.1:{port}"], capture_output=True, text=True, timeout=60)
        finally:
            stop.set()
            th.join()
    assert hz.returncode == 0, hz.stderr
    rate = float(hz.stdout.split(" Hz")[0].rsplit(" ", 1)[1])
    assert 80 <= rate <= 110, hz.stdout


def test_pub_refuses_bad_json(capsys):
    assert main(["topic", "pub", "hand/commands", "{not json", "--wait", "0"]) == 1
    assert "expected JSON" in capsys.readouterr().err
    assert main(["topic", "echo", "no/such/topic", "--duration", "0"]) == 1
