"""The exo node's port controller: the passivity controller on the actuator ports with
its PASSIVITY stream (``PassivityPort``, an ``ExoNode.port_controller``)."""

from __future__ import annotations

import numpy as np

from hardware import uhex
from hardware.clock import Clock
from teleop.bus import topics
from teleop.nodes.node import JointStatePublisher, every_n_cycles
from teleop.passivity import PassivityConfig, PassivityController


class PassivityPort:
    """``ExoNode.port_controller``: the passivity controller on the 5 actuator ports, plus
    its PASSIVITY stream (position = observed energy [J], velocity = port velocity
    [rad/s], effort = injected damping alpha [N m s/rad]) every ``publish_every`` calls.

    ``min_energy_j`` (5,) is the lowest observed energy of each port so far, ``reduced_steps``
    (5,) how many steps force reduction scaled each port's command (``PassivityConfig``).
    """

    def __init__(self, controller: PassivityController, bus=None, clock: Clock | None = None,
                 publish_every: int = 10) -> None:
        self.controller = controller
        self.clock = clock
        self.publish_every = max(1, int(publish_every))
        self._pub = JointStatePublisher(bus, topics.PASSIVITY, uhex.ACTUATOR_FULL_NAMES) if bus is not None else None
        self.calls = 0
        self.min_energy_j = np.zeros(controller.n_ports)
        self.max_alpha = np.zeros(controller.n_ports)
        self.reduced_steps = np.zeros(controller.n_ports, dtype=int)

    @classmethod
    def build(cls, bus, clock: Clock, *, rate_hz: float, publish_hz: float, enabled: bool, actuator_limit_nm,
              max_damping_nm_s_rad=()) -> "PassivityPort":
        """A port for an exo node at ``rate_hz`` publishing at ``publish_hz``; the actuator
        limits are the passivity controller's saturation; ``max_damping_nm_s_rad``: one cap
        or one per port (empty: the ``PassivityConfig`` default)."""
        caps = tuple(float(x) for x in np.atleast_1d(max_damping_nm_s_rad))
        extra = {"max_damping_nm_s_rad": caps if len(caps) > 1 else caps[0]} if caps else {}
        pc = PassivityConfig(enabled=enabled, torque_limit_nm=tuple(float(x) for x in actuator_limit_nm), **extra)
        every = every_n_cycles(rate_hz, publish_hz, "passivity port")
        return cls(PassivityController(1.0 / rate_hz, uhex.N_ACTUATORS, pc), bus, clock, every)

    def summary(self) -> dict:
        c = self.controller
        return {"enabled": c.config.enabled, "calls": self.calls,
                "min_energy_mj": [round(float(e) * 1e3, 4) for e in self.min_energy_j],
                "energy_mj": [round(float(e) * 1e3, 4) for e in c.energy_j],
                "dissipated_mj": [round(float(e) * 1e3, 4) for e in c.dissipated_j],
                "max_alpha_nm_s_rad": [round(float(a), 5) for a in self.max_alpha],
                "reduced_steps": [int(n) for n in self.reduced_steps]}

    def filter(self, motor_velocity_rad_s, torque_nm, dt_s: float) -> np.ndarray:
        tau_nm = self.controller.filter(motor_velocity_rad_s, torque_nm, dt_s)
        c = self.controller
        np.minimum(self.min_energy_j, c.energy_j, out=self.min_energy_j)
        np.maximum(self.max_alpha, c.alpha, out=self.max_alpha)
        self.reduced_steps += c.reduced
        if self._pub is not None and self.calls % self.publish_every == 0:
            self._pub.put(max(self.clock.now_s(), 0.0), position=c.energy_j, velocity=c.velocity_rad_s,
                          effort=c.alpha)
        self.calls += 1
        return tau_nm


# --------------------------------------------------------------------------- operator events
