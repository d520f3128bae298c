"""Session-shaped bus traffic for benchmarks, tests and demos of the recorder.

``SessionTraffic.step()`` publishes, at ``clock.now_s()``, every exograsp topic a teleop
session carries, each at its rate from ``teleop.bus.topics`` (states 200 Hz, commands and
monitoring 100 Hz, status 10 Hz), encoded with ``teleop.bus.codec`` and stamped with the
clock. Values are smooth known functions of time (``joint_values``), so a reader can check
exactly what was recorded. It is a load generator, not a simulation: for physics run the
real nodes (``teleop.nodes``).
"""

from __future__ import annotations

import json

import numpy as np
from teleop.bus import codec, topics


def joint_values(t_s: float, n: int, phase: float = 0.0) -> np.ndarray:
    """(n,) smooth values in [0, 1] rad: ``0.5 (1 - cos(2π 0.5 t + 0.3 j + phase))``."""
    j = np.arange(n)
    return 0.5 * (1.0 - np.cos(2 * np.pi * 0.5 * t_s + 0.3 * j + phase))


class SessionTraffic:
    """Publishes the session topics on ``bus``; call ``step()`` once per ``period_s``.
    ``rate_scale`` multiplies every topic's rate (load tests); ticks run at 200 Hz × scale."""

    def __init__(self, bus, clock, rate_scale: float = 1.0) -> None:
        self._codec, self._topics = codec, topics
        self.clock = clock
        base_rate_hz = topics.STATE_RATE_HZ * rate_scale
        self.period_s = 1.0 / base_rate_hz
        self._tick = 0
        self._pubs = {}
        self._every: dict[str, int] = {}
        for key, spec in topics.TOPICS.items():
            if key == topics.EVENTS or spec.rate_hz <= 0:
                continue
            self._pubs[key] = bus.publisher(key)
            self._every[key] = max(1, int(round(base_rate_hz / (spec.rate_hz * rate_scale))))
        self.published: dict[str, int] = {k: 0 for k in self._pubs}

    def _message(self, key: str, t_s: float):
        codec, topics = self._codec, self._topics
        spec = topics.TOPICS[key]
        if spec.msg_type == codec.JOINT_STATE:
            n = len(spec.names)
            phase = float(sum(map(ord, key)) % 7)
            return codec.joint_state(
                spec.names,
                position=joint_values(t_s, n, phase),
                velocity=joint_values(t_s, n, phase + 1.0),
                effort=joint_values(t_s, n, phase + 2.0) - 0.5,
                stamp_s=t_s,
            )
        if spec.msg_type == codec.POSE_STAMPED:
            pos = 0.1 * joint_values(t_s, 3)
            return codec.pose_stamped(pos, [1.0, 0.0, 0.0, 0.0], stamp_s=t_s)
        return codec.string_msg(json.dumps({"node": "traffic", "stamp_s": t_s, "tick": self._tick, "rate_hz": 100.0,
                                            "latency_ms": {"p50": 0.1, "p99": 0.5}}))

    def step(self) -> int:
        """Publish every topic due at this tick; returns how many messages went out."""
        t_s = self.clock.now_s()
        sent = 0
        for key, pub in self._pubs.items():
            if self._tick % self._every[key]:
                continue
            spec = self._topics.TOPICS[key]
            pub.put(self._codec.encode(spec.msg_type, self._message(key, t_s)))
            self.published[key] += 1
            sent += 1
        self._tick += 1
        return sent


def run_traffic(traffic: SessionTraffic, duration_s: float, keys=None, key_script: dict[int, str] | None = None,
                on_tick=None) -> int:
    """Step ``traffic`` once per period for ``duration_s`` on its clock (a ``SimClock`` jumps,
    a ``WallClock`` sleeps: real time); at tick ``i`` press the keys ``key_script[i]`` on
    ``keys`` (a ``recordings.keys.KeyEvents``); ``on_tick(i)`` after each tick.
    Returns the number of messages published."""
    clock, sent = traffic.clock, 0
    t0_s = clock.now_s()
    for i in range(int(round(duration_s / traffic.period_s))):
        sent += traffic.step()
        for key in (key_script or {}).get(i, ""):
            sent += len(keys.handle_key(key))
        if on_tick is not None:
            on_tick(i)
        clock.sleep_until_s(t0_s + (i + 1) * traffic.period_s)
    return sent
