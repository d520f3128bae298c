"""``exograsp emulate uhex`` and ``exograsp node exo --driver uhex-can --can-*`` as real
processes on python-can's udp_multicast bus (a group and port of this test only)."""

import json
import os
import random
import subprocess
import sys

import pytest

from tests.device_helpers import free_endpoint, free_udp_port, run_node_acked

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]



def _can_flags() -> list[str]:
    port = free_udp_port()
    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    return ["--can-interface", "udp_multicast", "--can-channel", group, "--can-udp-port", str(port)]


def test_the_exo_node_runs_on_the_can_driver_against_the_emulator():
    can = _can_flags()
    emu = subprocess.Popen([sys.executable, "-m", "exograsp", "emulate", "uhex", *can, "--program", "power_sphere",
                            "--state-hz", "200", "--duration", "60"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ})
    try:
        assert emu.stdout.readline().split() == ["udp_multicast", can[3]]
        node = run_node_acked(["exo", "--driver", "uhex-can", *can, "--duration", "2",
                               "--set", "exo.options.state_timeout_s=2.0", "--set", "exo.options.heartbeat_timeout_s=2.0"],
                              "exo")  # (generous staleness limits: a loaded CI machine)
        assert node.returncode == 0, node.stderr[-2000:]
        summary = json.loads(node.stdout.strip().splitlines()[-1])
        assert summary["event"] == "stopped" and summary["driver"] == "UHexCanExo", summary
        assert summary["counters"]["cycles"] > 200 and summary["counters"]["published"] > 40, summary  # (a loaded machine)
    finally:
        emu.terminate()
        out, err = emu.communicate(timeout=20)
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["stopped"] == "uhex" and stats["commands"] > 500 and stats["rejects"] == {}, stats


def test_can_options_are_options_of_the_can_driver_only(capsys):
    from exograsp.cli import main

    assert main(["node", "exo", "--driver", "sim", "--can-channel", "can1", "--duration", "0.1",
                 "--listen", free_endpoint()]) == 2
    assert "exo.options.channel: unknown key; valid keys of [exo.options]" in capsys.readouterr().err
