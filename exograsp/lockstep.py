"""Lockstep session: the exo, hand and teleop nodes (and an optional recorder) stepped in
one process on a ``SimClock`` with a ``LocalBus``.

The nodes come from the same builder as the real-time children (``exograsp.build``), so
the control code and every setting are the same; deterministic for a seed, as fast as the
CPU allows::

    session = LockstepSession(load_spec(values={"scenario.object.name": "sphere", "session.seed": 3}))
    result = session.run()          # calibration first if the operator has none stored
    result.min_port_energy_j, result.trace["hand_current_a"], ...

``recorder_factory(bus, clock, metadata) -> recorder`` (anything with ``close()``) is
injected by ``exograsp.session_cli``; it subscribes first, so it sees every message.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from exograsp import sim_scenario
from exograsp.build import build_nodes
from exograsp.session import prepare, session_metadata
from exograsp.spec import SessionSpec
from hardware.clock import SimClock
from teleop.bus import LocalBus, codec, topics
from teleop.calibration import Calibration
from teleop.runner import run_lockstep, schedule


@dataclass
class LockstepTrace:
    """Per teleop cycle (N = cycles): ``t_s`` (N,), ``q14_rad`` (N, 14) operator joints,
    ``hand_q_rad`` / ``hand_current_a`` (N, 9), ``tau_actuator_nm`` (N, 5) commanded,
    ``tau_applied_nm`` (N, 5) after the passivity port, ``energy_j`` (N, 5) port energies."""

    t_s: list = field(default_factory=list)
    q14_rad: list = field(default_factory=list)
    hand_q_rad: list = field(default_factory=list)
    hand_current_a: list = field(default_factory=list)
    tau_actuator_nm: list = field(default_factory=list)
    tau_applied_nm: list = field(default_factory=list)
    energy_j: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


@dataclass
class LockstepResult:
    """What a lockstep run observed (see ``LockstepTrace`` for the shapes)."""

    spec: SessionSpec
    cycles: int
    trace: dict[str, np.ndarray]
    min_port_energy_j: np.ndarray
    events: list[dict]
    teleop_status: dict
    calibration: Calibration
    calibrated_now: bool


class LockstepSession:
    """Builds every node of ``spec`` on one ``SimClock`` and ``LocalBus``; ``calibration``
    skips the operator's file (tests), ``calibrate(spec)`` runs when there is none
    (default: the virtual operator's routine for a sim exo)."""

    def __init__(self, spec: SessionSpec, *, recorder_factory: Callable | None = None,
                 calibration: Calibration | None = None, trace: bool = True, calibrate: Callable | None = None,
                 scene=None) -> None:
        self.calibrated_now = False
        if calibration is None:
            calibrate = calibrate or (sim_scenario.virtual_calibration if spec.exo.driver == "sim" else None)
            spec, calibration, self.calibrated_now = prepare(spec, calibrate)
        self.spec, self.calibration = spec, calibration
        self.clock, self.bus = SimClock(), LocalBus()
        self.recorder = None
        if recorder_factory is not None:  # first subscriber: it sees every message
            self.recorder = recorder_factory(self.bus, self.clock, session_metadata(spec, calibration))
        self.built = build_nodes(spec, self.bus, self.clock, calibration=calibration, scene=scene)
        self.exo, self.hand, self.teleop = (self.built.nodes[n] for n in ("exo", "hand", "teleop"))
        self.port = self.built.port
        self.events: list[dict] = []
        self.bus.subscribe(topics.EVENTS, self._on_event)
        self._trace = LockstepTrace() if trace else None
        _, every = schedule(self.nodes)  # the base cycles of one teleop period, as run_lockstep steps them
        self._teleop_every = every[self.nodes.index(self.teleop)]
        if self.built.operator_events is not None:  # everything listens: the operator starts at t = 0
            self.bus.publisher(topics.CONTROL).put(codec.json_payload({"start_operator": True}))
            self.built.operator_events.poll()

    def _on_event(self, key: str, payload: bytes) -> None:
        self.events.append(codec.json_from_payload(payload))

    def _on_cycle(self, k: int) -> None:
        self.built.on_cycle(k)
        if self._trace is None or k % self._teleop_every:
            return
        tr, exo_state, hand_state = self._trace, self.exo.last_state, self.hand.last_state
        if exo_state is None or hand_state is None:
            return
        tr.t_s.append(self.clock.now_s())
        tr.q14_rad.append(exo_state.joint_position_rad)
        tr.hand_q_rad.append(hand_state.channel_position_rad)
        tr.hand_current_a.append(hand_state.channel_current_a)
        tr.tau_actuator_nm.append(self.teleop.tau_actuator_nm.copy())
        tr.tau_applied_nm.append(self.exo.last_torque_nm.copy())
        tr.energy_j.append(self.port.controller.energy_j.copy())

    @property
    def nodes(self) -> list:
        """Stepping order per base cycle: devices first (states out), then the teleop law."""
        return self.built.ordered

    def run(self, duration_s: float | None = None, progress: bool = False,
            on_cycle: Callable[[int], None] | None = None) -> LockstepResult:
        def cycle(k: int) -> None:
            self._on_cycle(k)
            if on_cycle is not None:
                on_cycle(k)

        duration_s = self.spec.session.duration_s if duration_s is None else duration_s
        cycles = run_lockstep(self.nodes, self.clock, duration_s, on_cycle=cycle, progress=progress)
        return LockstepResult(
            spec=self.spec, cycles=cycles,
            trace=self._trace.arrays() if self._trace is not None else {},
            min_port_energy_j=self.port.min_energy_j.copy(), events=list(self.events),
            teleop_status=dict(self.teleop.status), calibration=self.calibration,
            calibrated_now=self.calibrated_now,
        )

    def close(self) -> None:
        self.built.close()
        if self.recorder is not None:
            self.recorder.close()
        self.bus.close()

    def __enter__(self) -> "LockstepSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
