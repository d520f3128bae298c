"""The exoskeleton node: a U-HEx driver (real or simulated) on the bus.

Each cycle (``rate_hz``, 1 kHz by default)::

    state = driver.read()
    every rate_hz/publish_hz cycles: publish EXO_JOINT_STATES, EXO_MOTOR_STATES
    if a valid EXO_MOTOR_COMMANDS came within command_timeout_s:
        tau_nm = port_controller.filter(state.motor_position_rad, command_nm, period_s)
                 (or command_nm without a port controller)
        (zero torque, counted in port_errors, when the controller refuses its input)
    else:
        tau_nm = 0          (from the first cycle after the timeout; the controller only observes)
    apply queued e-stop messages; tau_nm = ExoGuard(tau_nm): clipped to the torque limits, no
    push beyond an actuator's range, zero while the e-stop is latched (a runaway actuator or a
    non-finite encoder latches it; it holds until an explicit reset)
    applied = driver.write(tau_nm); port_controller.applied(applied)
    driver.advance(period_s) (simulated devices only)

Unlike the hand node the last command is re-applied every cycle (a torque, not a target),
through the port controller, which sees every cycle and is told the torque really applied
(clipped by the driver, zeroed when stale, refused or stopped), so its observed energy stays
exact. Every safety action is an event on EVENTS (``kind: "safety"``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hardware import uhex
from hardware.clock import Clock
from hardware.driver import DriverState, ExoDriver
from hardware.errors import HardwareError
from hardware.types import ExoCommand

from teleop.bus import codec, topics
from teleop.errors import TeleopError
from teleop.nodes.node import Bus, DeviceNode, JointCommandInbox, JointStatePublisher
from teleop.nodes.safety_link import SafetyLink
from teleop.safety import ExoGuard, ExoLimits


class PortController(Protocol):
    def filter(self, motor_position_rad: np.ndarray, torque_nm: np.ndarray, dt_s: float) -> np.ndarray:
        """Torques to apply (5,) [N m] from actuator angles (5,) [rad] and commands (5,) [N m]."""

    def observe(self, motor_position_rad: np.ndarray, dt_s: float) -> None:
        """A cycle without a command: book the port's last step only."""

    def applied(self, torque_nm: np.ndarray) -> None:
        """The torques the driver really applied this cycle (5,) [N m]."""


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
                 port_controller: PortController | None = None, limits: ExoLimits | None = None) -> None:
        super().__init__(driver, bus, clock, config or ExoNodeConfig())
        self.guard = ExoGuard(limits)
        self.safety = SafetyLink(bus, self.guard.estop, clock, logging.getLogger("teleop.exo_node.safety"))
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
        self.safety.poll()
        port = self.port_controller
        fresh = self.inbox.fresh()
        tau_nm = self.inbox.latest[0] if fresh else np.zeros(uhex.N_ACTUATORS)
        self.stale_cycles += int(not fresh)
        if port is not None:
            try:
                if fresh:
                    tau_nm = port.filter(state.motor_position_rad, tau_nm, self.period_s)
                else:
                    port.observe(state.motor_position_rad, self.period_s)
            except TeleopError as exc:  # e.g. a non-finite encoder angle: zero torque this cycle
                self.port_errors.reject("port_controller", str(exc))
                tau_nm = np.zeros(uhex.N_ACTUATORS)
        safe_nm, events = self.guard.torque_nm(tau_nm, state.motor_position_rad, state.motor_velocity_rad_s, now_s)
        self.safety.publish(events)
        applied = self.driver.write(ExoCommand(motor_torque_nm=safe_nm, stamp_s=now_s))
        if port is not None:
            port.applied(applied.values)
        self.clipped += int(applied.any_clipped or any(abs(t) > lim for t, lim in zip(
            np.asarray(tau_nm, dtype=float).tolist(), self.guard.torque.tolist())))
        self.last_torque_nm = applied.values

    def _safe_state(self, now_s: float) -> None:
        """Zero torque, if the device still takes a command (its own timeout zeroes it otherwise)."""
        self.last_torque_nm = np.zeros(uhex.N_ACTUATORS)
        try:
            self.driver.write(ExoCommand(motor_torque_nm=self.last_torque_nm, stamp_s=now_s))
        except HardwareError:
            pass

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
            "read_errors": self.read_errors.total,
            "estops": self.guard.estop.stops,
            "estop_latched": int(self.guard.estop.latched),
            "safety_rejected": self.safety.rejects.total,
        }

    def close(self) -> None:
        self.inbox.close()
        self.safety.close()
        getattr(self.port_controller, "close", lambda: None)()
        try:  # leave the operator's hand free
            if self.driver.state is DriverState.READY:
                self.driver.write(ExoCommand(motor_torque_nm=np.zeros(uhex.N_ACTUATORS), stamp_s=self.clock.now_s()))
        finally:
            self.driver.disconnect()
