"""The exo node's port controller: the passivity controller on the actuator ports with
its PASSIVITY stream (``PassivityPort``, an ``ExoNode.port_controller``)."""

from __future__ import annotations

import numpy as np

from hardware import uhex
from hardware.clock import Clock
from teleop.bus import topics
from teleop.nodes.node import JointStatePublisher
from teleop.passivity import PassivityController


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

    def summary(self) -> dict:
        c = self.controller
        return {"enabled": c.config.enabled, "calls": self.calls,
                "min_energy_mj": [round(float(e) * 1e3, 4) for e in self.min_energy_j],
                "energy_mj": [round(float(e) * 1e3, 4) for e in c.energy_j],
                "forfeited_mj": [round(float(e) * 1e3, 4) for e in c.forfeited_j],
                "port_mass_nm_s_rad": [round(float(1.0 / k), 5) for k in c.kappa],
                "max_alpha_nm_s_rad": [round(float(a), 5) for a in self.max_alpha],
                "reduced_steps": [int(n) for n in self.reduced_steps]}

    def filter(self, motor_position_rad, torque_nm, dt_s: float) -> np.ndarray:
        tau_nm = self.controller.filter(motor_position_rad, torque_nm, dt_s)
        self._note_control()
        self._after_cycle()
        return tau_nm

    def _note_control(self) -> None:
        c = self.controller
        np.maximum(self.max_alpha, c.alpha, out=self.max_alpha)
        self.reduced_steps += c.reduced

    def observe(self, motor_position_rad, dt_s: float) -> None:
        self.controller.observe(motor_position_rad, dt_s)
        self._after_cycle()

    def applied(self, torque_nm) -> None:
        self.controller.applied(torque_nm)

    def _after_cycle(self) -> None:
        c = self.controller
        np.minimum(self.min_energy_j, c.energy_j, out=self.min_energy_j)
        if self._pub is not None and self.calls % self.publish_every == 0:
            self._pub.put(max(self.clock.now_s(), 0.0), position=c.energy_j, velocity=c.velocity_rad_s,
                          effort=c.alpha)
        self.calls += 1


# --------------------------------------------------------------------------- operator events
