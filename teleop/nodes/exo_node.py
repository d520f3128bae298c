"""The exoskeleton node: a U-HEx driver (real or simulated) on the bus.

Each cycle (``rate_hz``, 1 kHz by default)::

    state = driver.read()
    every rate_hz/publish_hz cycles: publish EXO_JOINT_STATES, EXO_MOTOR_STATES
    if a valid EXO_MOTOR_COMMANDS came within command_timeout_s:
        tau_nm = port_controller.filter(state.motor_velocity_rad_s, command_nm, period_s)
                 (or command_nm without a port controller)
        (zero torque, counted in port_errors, when the controller refuses its input)
    else:
        tau_nm = 0          (from the first cycle after the timeout; the controller is skipped)
    driver.write(tau_nm); driver.advance(period_s) (simulated devices only)

Unlike the hand node the last command is re-applied every cycle (a torque, not a target),
through the port controller, which must see every cycle to observe the port energy.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hardware import uhex
from hardware.clock import Clock
from hardware.driver import DriverState, ExoDriver
from hardware.types import ExoCommand

from teleop.bus import codec, topics
from teleop.errors import TeleopError
from teleop.nodes.node import Bus, DeviceNode, JointCommandInbox, JointStatePublisher


class PortController(Protocol):
    def filter(self, motor_velocity_rad_s: np.ndarray, torque_nm: np.ndarray, dt_s: float) -> np.ndarray:
        """Torques to apply (5,) [N m] from port velocities (5,) [rad/s] and commands (5,) [N m]."""


@dataclass(frozen=True)
class ExoNodeConfig:
    """``rate_hz``: driver cycle [Hz] (1000); ``publish_hz``: state topics [Hz] (200, must
    divide ``rate_hz``); ``command_timeout_s``: commands older than this are stale and the
    actuators get zero torque (0.05 s = 5 teleop periods)."""

    rate_hz: float = 1000.0
    publish_hz: float = topics.STATE_RATE_HZ
    command_timeout_s: float = 0.05



class ExoNode(DeviceNode):
    """Wraps any ``ExoDriver``; brings it to READY on construction (connect, calibrate)."""

    name = "exo"

    def __init__(self, driver: ExoDriver, bus: Bus, clock: Clock, config: ExoNodeConfig | None = None,
                 port_controller: PortController | None = None) -> None:
        super().__init__(driver, bus, clock, config or ExoNodeConfig())
        self.port_controller = port_controller
        self.joints = JointStatePublisher(bus, topics.EXO_JOINT_STATES, uhex.JOINT_FULL_NAMES)
        self.motors = JointStatePublisher(bus, topics.EXO_MOTOR_STATES, uhex.ACTUATOR_FULL_NAMES)
        self.inbox = JointCommandInbox(bus, topics.EXO_MOTOR_COMMANDS, uhex.ACTUATOR_FULL_NAMES, "effort", clock,
                                       self.config.command_timeout_s, logging.getLogger("teleop.exo_node"))
        self.clipped = 0
        #: Cycles whose port controller refused its input (the actuators got zero torque).
        self.port_errors = codec.RejectCounter(logging.getLogger("teleop.exo_node.port"))
        self.last_torque_nm = np.zeros(uhex.N_ACTUATORS)

    def _command(self, state, now_s: float) -> None:
        if self.inbox.fresh():
            tau_nm = self.inbox.latest[0]
            if self.port_controller is not None:
                try:
                    tau_nm = self.port_controller.filter(state.motor_velocity_rad_s, tau_nm, self.period_s)
                except TeleopError as exc:  # e.g. a non-finite encoder velocity: zero torque this cycle
                    self.port_errors.reject("port_controller", str(exc))
                    tau_nm = np.zeros(uhex.N_ACTUATORS)
        else:
            tau_nm = np.zeros(uhex.N_ACTUATORS)
            self.stale_cycles += 1
        applied = self.driver.write(ExoCommand(motor_torque_nm=tau_nm, stamp_s=now_s))
        self.clipped += int(applied.any_clipped)
        self.last_torque_nm = applied.values

    def _publish(self, s) -> None:
        self.joints.put(s.stamp_s, s.joint_position_rad, s.joint_velocity_rad_s)
        self.motors.put(s.stamp_s, s.motor_position_rad, s.motor_velocity_rad_s, s.motor_torque_nm)

    def counters(self) -> dict:
        return {
            "cycles": self.cycles,
            "published": self.joints.count,
            "commands_received": self.inbox.received,
            "commands_rejected": self.inbox.rejects.total,
            "commands_shed": self.inbox.budget.shed,
            "torques_clipped": self.clipped,
            "port_errors": self.port_errors.total,
            "stale_cycles": self.stale_cycles,
        }

    def close(self) -> None:
        self.inbox.close()
        try:  # leave the operator's hand free
            if self.driver.state is DriverState.READY:
                self.driver.write(ExoCommand(motor_torque_nm=np.zeros(uhex.N_ACTUATORS), stamp_s=self.clock.now_s()))
        finally:
            self.driver.disconnect()
