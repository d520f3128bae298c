"""Lockstep session: the exo, hand and teleop nodes (and an optional recorder) stepped in
one process on a ``SimClock`` with a ``LocalBus``.

Same node objects and control code as the real-time session, deterministic for a seed,
as fast as the CPU allows::

    session = LockstepSession(SessionConfig(object_name="sphere", seed=3))
    result = session.run()          # calibration first if the operator has none stored
    result.min_port_energy_j, result.hand_current_a, ...

The simulated drivers are looked up by name (``hardware.registry``), so ``teleop`` does
not import ``sim_backend``; the virtual operator is the one the sim exo creates for the
program. Injected by the app layer (``exograsp.session_cli``):
``recorder_factory(bus, clock, metadata) -> recorder`` (anything with ``close()``) and
``hand_factory(clock) -> (hand_driver, hook(k) | None)`` (the simulated wrist placement),
``exo_factory(clock) -> exo_driver`` (the simulated exo with its operator program)
and ``calibrate(config) -> (Calibration, MappingConfig)`` (the calibration routine, run
when the operator has no stored calibration).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hardware.clock import SimClock
from hardware.registry import open_exo_driver, open_hand_driver
from hardware.uhex_kinematics import UHexKinematics
from teleop.bus import codec, topics
from teleop.bus import LocalBus
from teleop.calibration import Calibration
from teleop.mapping import MappingConfig
from teleop.nodes import ExoNode, ExoNodeConfig, HandNode, HandNodeConfig
from teleop.runner import run_lockstep, schedule
from exograsp.session import SessionConfig, load_or_calibrate, session_metadata
from teleop.nodes.ports import OperatorEvents, PassivityPort
from teleop.teleop_node import TeleopLaws, TeleopNode

log = logging.getLogger(__name__)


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

    config: SessionConfig
    cycles: int
    trace: dict[str, np.ndarray]
    min_port_energy_j: np.ndarray
    events: list[dict]
    teleop_status: dict
    calibration: Calibration
    calibrated_now: bool


class LockstepSession:
    """Builds the nodes of ``config`` on one ``SimClock`` and ``LocalBus``."""

    def __init__(self, config: SessionConfig | None = None, *, recorder_factory: Callable | None = None,
                 calibration: tuple[Calibration, MappingConfig] | None = None, trace: bool = True,
                 hand_factory: Callable | None = None, exo_factory: Callable | None = None,
                 calibrate: Callable | None = None) -> None:
        self.config = c = config or SessionConfig()
        self.clock = SimClock()
        self.bus = LocalBus()
        self.kinematics = UHexKinematics()
        self.calibrated_now = False
        if calibration is None:
            calibration, self.calibrated_now = load_or_calibrate(c, calibrate)
        self.calibration, self.mapping_config = calibration
        if exo_factory is not None:
            self.exo_driver = exo_factory(self.clock)
        else:
            self.exo_driver = open_exo_driver(c.exo_driver, **_sim_kwargs("exo", c, self.clock))
        self._hand_hook = None
        if hand_factory is not None:  # the app layer's simulated placement (see exograsp.session_cli)
            self.hand_driver, self._hand_hook = hand_factory(self.clock)
        else:
            self.hand_driver = open_hand_driver(c.hand_driver, **_sim_kwargs("hand", c, self.clock))
        self.port = PassivityPort.build(self.bus, self.clock, rate_hz=c.exo_rate_hz,
                                        publish_hz=c.passivity_publish_hz, enabled=c.passivity,
                                        actuator_limit_nm=self.kinematics.actuator_limit_nm,
                                        max_damping_nm_s_rad=c.passivity_max_damping_nm_s_rad)
        self.recorder = None
        if recorder_factory is not None:  # first subscriber: it sees every message
            self.recorder = recorder_factory(self.bus, self.clock, session_metadata(c, self.calibration))
        self.hand = HandNode(self.hand_driver, self.bus, self.clock, HandNodeConfig(rate_hz=c.hand_rate_hz))
        self.exo = ExoNode(self.exo_driver, self.bus, self.clock, ExoNodeConfig(rate_hz=c.exo_rate_hz),
                           port_controller=self.port)
        self.teleop = TeleopNode(self.bus, self.clock, c.teleop, kinematics=self.kinematics,
                                 laws=TeleopLaws.default(self.calibration, self.mapping_config,
                                                         feedback_gain=c.teleop.feedback_gain,
                                                         actuator_limit_nm=self.kinematics.actuator_limit_nm))
        self.operator_events = OperatorEvents.for_driver(self.exo_driver, self.bus, self.clock)
        self.events: list[dict] = []
        self.bus.subscribe(topics.EVENTS, self._on_event)
        self._trace = LockstepTrace() if trace else None
        _, every = schedule(self.nodes)  # the base cycles of one teleop period, as run_lockstep steps them
        self._teleop_every = every[self.nodes.index(self.teleop)]

    def _on_event(self, key: str, payload: bytes) -> None:
        self.events.append(codec.json_from_payload(payload))

    def _on_cycle(self, k: int) -> None:
        if self._hand_hook is not None:
            self._hand_hook(k)
        if self.operator_events is not None:
            self.operator_events.poll()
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
        return [self.exo, self.hand, self.teleop]

    def run(self, duration_s: float | None = None, progress: bool = False,
            on_cycle: Callable[[int], None] | None = None) -> LockstepResult:
        def cycle(k: int) -> None:
            self._on_cycle(k)
            if on_cycle is not None:
                on_cycle(k)

        duration_s = self.config.duration_s if duration_s is None else duration_s
        cycles = run_lockstep(self.nodes, self.clock, duration_s, on_cycle=cycle, progress=progress)
        return LockstepResult(
            config=self.config, cycles=cycles,
            trace=self._trace.arrays() if self._trace is not None else {},
            min_port_energy_j=self.port.min_energy_j.copy(), events=list(self.events),
            teleop_status=dict(self.teleop.status), calibration=self.calibration,
            calibrated_now=self.calibrated_now,
        )

    def close(self) -> None:
        for node in (self.teleop, self.exo, self.hand):
            try:
                node.close()
            except Exception as exc:  # closing must not hide the run's result
                log.warning("closing %s: %s", node.name, exc)
        if self.recorder is not None:
            self.recorder.close()
        self.bus.close()

    def __enter__(self) -> "LockstepSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _sim_kwargs(kind: str, c: SessionConfig, clock) -> dict:
    """Constructor arguments of the simulated drivers (none for real ones but the clock)."""
    kwargs: dict = {"clock": clock}
    if kind == "hand" and c.hand_driver == "sim":
        kwargs["obj"] = c.object_name
    if kind == "exo" and c.exo_driver == "sim" and c.program:
        kwargs["program"] = c.program
    return kwargs
