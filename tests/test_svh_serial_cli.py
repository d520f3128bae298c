"""``exograsp emulate svh`` and ``exograsp node hand --driver svh-serial --port`` as real processes."""

import json
import os
import subprocess
import sys

import pytest

from tests.device_helpers import free_endpoint, run_node_acked

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]



def _exograsp(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "exograsp", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ}, **kw)


def test_the_hand_node_runs_on_the_serial_driver_against_the_emulator(tmp_path):
    link = tmp_path / "svh"
    emu = _exograsp("emulate", "svh", "--link", str(link), "--speed-gain", "100", "--duration", "60")
    try:
        assert emu.stdout.readline().strip() == str(link)
        assert os.path.realpath(link).startswith("/dev/pts/")
        node = run_node_acked(["hand", "--driver", "svh-serial", "--port", str(link), "--duration", "2"], "hand")
        assert node.returncode == 0, node.stderr[-2000:]
        summary = json.loads(node.stdout.strip().splitlines()[-1])
        assert summary["event"] == "stopped" and summary["driver"] == "SvhSerialHand", summary
        assert summary["counters"]["cycles"] > 200 and summary["counters"]["published"] > 40, summary  # (a loaded machine)
    finally:
        emu.terminate()
        out, err = emu.communicate(timeout=20)
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["stopped"] == "svh" and stats["commands"]["SET_CONTROL_COMMAND_ALL"] > 100, stats
    assert stats["rejected"] == {} and not link.exists()


def test_port_is_an_option_of_the_serial_driver_only(capsys):
    from exograsp.cli import main

    assert main(["node", "hand", "--driver", "sim", "--port", "/dev/null", "--duration", "0.1",
                 "--listen", free_endpoint()]) == 2
    assert "hand.options.port: unknown key; valid keys of [hand.options]" in capsys.readouterr().err
