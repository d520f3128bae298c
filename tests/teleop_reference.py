"""The teleop law on a recorded input sequence, as the equality test and its reference use it.

``tests/data/teleop_inputs.npz``: 1.5 s of operator joints and hand channel states from a
lockstep glass grasp (``benchmarks/teleop_cycle.py --capture``). ``scenario_inputs`` cuts
the exo stream for 80 ms (the watchdog expires, the hand is held, the feedback is zero and
then fades in again). ``outputs(node_factory)`` replays them into a 1 kHz teleop node.

``python tests/teleop_reference.py`` wrote ``tests/data/teleop_reference.npz`` with the
teleop node as it was before its cycle was optimised (commit "teleop reference outputs");
the test compares every later implementation to it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hardware.uhex_kinematics import UHexKinematics
from teleop.bus import topics
from teleop.calibration import Calibration
from exograsp.replay_inputs import replay
from teleop.teleop_node import TeleopLaws, TeleopNode, TeleopNodeConfig

DATA = Path(__file__).parent / "data"
N_CYCLES = 1000
GAP_S = (0.60, 0.68)
#: Monitoring topics are compared every 10th cycle (100 Hz at a 1 kHz loop).
MONITOR_EVERY = 10


def scenario_inputs() -> dict:
    inputs = dict(np.load(DATA / "teleop_inputs.npz"))
    t = inputs["exo_t_s"]
    keep = ~((t > GAP_S[0]) & (t < GAP_S[1]))
    for k in ("exo_t_s", "exo_q_rad"):
        inputs[k] = inputs[k][keep]
    return inputs


def make_node(bus, clock, **config) -> TeleopNode:
    return TeleopNode(bus, clock, TeleopNodeConfig(rate_hz=1000.0, feedback_ramp_s=0.3, **config),
                      laws=TeleopLaws.default(Calibration.nominal()), kinematics=UHexKinematics())


def outputs(make=make_node) -> dict[str, np.ndarray]:
    """Per cycle: ``hand_target_rad`` (N, 9), ``tau_actuator_nm`` (N, 5); every
    ``MONITOR_EVERY``-th cycle: ``tau_operator_nm`` (N/10, 14), ``rendering_error_nm`` (N/10, 5)."""
    got, _ = replay(make, scenario_inputs(), N_CYCLES)
    hand, motor = got[topics.HAND_COMMANDS], got[topics.EXO_MOTOR_COMMANDS]
    fb, rend = got[topics.FEEDBACK], got[topics.RENDERING]
    fb_at = {c: i for i, c in enumerate(fb["cycle"])}
    rend_at = {c: i for i, c in enumerate(rend["cycle"])}
    cycles = range(0, N_CYCLES, MONITOR_EVERY)
    return {
        "hand_cycle": hand["cycle"], "hand_target_rad": hand["position"],
        "motor_cycle": motor["cycle"], "tau_actuator_nm": motor["effort"],
        "tau_operator_nm": np.array([fb["effort"][fb_at[c]] for c in cycles]),
        "rendering_error_nm": np.array([rend["position"][rend_at[c]] for c in cycles]),
    }


if __name__ == "__main__":
    np.savez_compressed(DATA / "teleop_reference.npz", **outputs())
    print("wrote", DATA / "teleop_reference.npz")
