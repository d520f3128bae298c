"""Feed a teleop node a recorded input sequence and collect what it publishes.

An input sequence is the two streams the teleop node reads, as arrays (from a lockstep
session or a recording): ``exo_t_s`` (N,) arrival times, ``exo_q_rad`` (N, 14) and
optionally ``exo_v_rad_s``; ``hand_t_s`` (M,), ``hand_q_rad``, ``hand_i_a`` (M, 9) and
optionally ``hand_v_rad_s`` (velocities default to zero: the node does not read them).
``replay`` steps a ``TeleopNode`` on a ``SimClock`` and a ``LocalBus`` every
``node.period_s``; before each cycle every input whose arrival time has come is published
(re-encoded as JointStates, stamped with their arrival time). It returns, per output
topic, the cycle index of every message and its decoded fields, so two implementations of
the law can be compared on the same inputs, and ``benchmarks/teleop_cycle.py`` can time
and profile the cycle without the physics.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from hardware import svh, uhex
from hardware.clock import SimClock
from teleop.bus import LocalBus, codec, topics

OUTPUT_TOPICS = (topics.HAND_COMMANDS, topics.EXO_MOTOR_COMMANDS, topics.FEEDBACK, topics.RENDERING)


def input_payloads(inputs: dict) -> list[tuple[float, str, bytes]]:
    """``(t_s, key, payload)`` of every input message, in arrival order."""
    out = []
    exo_v = inputs.get("exo_v_rad_s", np.zeros_like(inputs["exo_q_rad"]))
    hand_v = inputs.get("hand_v_rad_s", np.zeros_like(inputs["hand_q_rad"]))
    for t, q, v in zip(inputs["exo_t_s"], inputs["exo_q_rad"], exo_v):
        msg = codec.joint_state(uhex.JOINT_FULL_NAMES, q, v, stamp_s=float(t))
        out.append((float(t), topics.EXO_JOINT_STATES, codec.encode(codec.JOINT_STATE, msg)))
    for t, q, v, i in zip(inputs["hand_t_s"], inputs["hand_q_rad"], hand_v, inputs["hand_i_a"]):
        msg = codec.joint_state(svh.CHANNEL_FULL_NAMES, q, v, i, stamp_s=float(t))
        out.append((float(t), topics.HAND_CHANNEL_STATES, codec.encode(codec.JOINT_STATE, msg)))
    out.sort(key=lambda m: m[0])
    return out


def replay(make_node, inputs: dict, n_cycles: int, *, decode: bool = True, before_cycle=None):
    """Run ``make_node(bus, clock)`` (a ``TeleopNode``) for ``n_cycles`` on ``inputs``.

    Returns ``{topic: {"cycle": (K,), "position": (K, n), "velocity": ..., "effort": ...}}``
    (``decode=False``: only the message counts per topic) and the node.
    ``before_cycle(k, node)`` runs before cycle ``k`` (e.g. to start a profiler)."""
    bus, clock = LocalBus(), SimClock()
    collected: dict = defaultdict(lambda: defaultdict(list))
    cycle = [0]

    def on_output(key: str, payload: bytes) -> None:
        c = collected[key]
        c["cycle"].append(cycle[0])
        if decode:
            js = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, payload))
            for f in ("position", "velocity", "effort"):
                c[f].append(getattr(js, f))

    for key in OUTPUT_TOPICS:
        bus.subscribe(key, on_output)
    node = make_node(bus, clock)
    pubs = {k: bus.publisher(k) for k in (topics.EXO_JOINT_STATES, topics.HAND_CHANNEL_STATES)}
    messages = input_payloads(inputs)
    i = 0
    for k in range(n_cycles):
        t_s = k * node.period_s
        while i < len(messages) and messages[i][0] <= t_s + 1e-12:
            clock.sleep_until_s(messages[i][0])
            pubs[messages[i][1]].put(messages[i][2])
            i += 1
        clock.sleep_until_s(t_s)
        cycle[0] = k
        if before_cycle is not None:
            before_cycle(k, node)
        node.step()
    node.close()
    bus.close()
    return {key: {f: np.asarray(v) for f, v in c.items()} for key, c in collected.items()}, node
