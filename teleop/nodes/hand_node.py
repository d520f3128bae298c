"""The hand node: an SVH driver (real or simulated) on the bus.

Each cycle (``rate_hz``, 1 kHz by default)::

    state = driver.read()
    every rate_hz/publish_hz cycles: publish HAND_CHANNEL_STATES, HAND_JOINT_STATES
                                     (and OBJECT_POSE, WRIST_POSE for a simulated scene)
    apply queued e-stop messages (exograsp/safety/estop); watch speeds, currents, torques (HandLimits)
    channel_port.observe(state)          (two-port passivity only: book the step, send the energy)
    if the e-stop is latched: hold the position the hand had when it latched (written once),
                              commands are ignored until an explicit reset
    elif a new valid HAND_COMMANDS arrived within command_timeout_s (or the two-port's
         shortened target is still catching up with the newest):
        driver.write(targets (two-port: channel_port.target), clipped to the ranges, teleop.safety.HandGuard)
    else: nothing is written, the hand holds the last target it was given
    driver.advance(period_s)            (simulated devices only)

Every safety action is an event on EVENTS (``kind: "safety"``).

Commands: ``position`` holds the 9 channel targets [rad] (``names`` empty or the channel
names in any order); out-of-range targets are clipped by the safety guard and counted.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hardware import svh
from hardware.clock import Clock
from hardware.driver import HandDriver
from hardware.types import HandCommand

from teleop.bus import codec, layouts, topics
from teleop.nodes.node import Bus, DeviceNode, JointCommandInbox, JointStatePublisher
from teleop.nodes.safety_link import SafetyLink
from teleop.safety import HandGuard, HandLimits

log = logging.getLogger(__name__)

#: (20, 9) 1 where a joint is driven by a channel: joint effort = its master channel's torque.
_MASTER = (svh.coupling_matrix() != 0).astype(float)


@dataclass(frozen=True)
class HandNodeConfig:
    """``rate_hz``: driver cycle [Hz] (1000); ``publish_hz``: state topics [Hz] (200, must
    divide ``rate_hz``); ``command_timeout_s``: commands older than this are stale and the
    hand holds its last target (0.1 s = 10 teleop periods); ``publish_poses``: publish the
    simulated object and wrist poses when the driver has them (True)."""

    rate_hz: float = 1000.0
    publish_hz: float = topics.STATE_RATE_HZ
    command_timeout_s: float = 0.1
    publish_poses: bool = True



class HandNode(DeviceNode):
    """Wraps any ``HandDriver``; brings it to READY on construction (connect, home)."""

    name = "hand"

    def __init__(self, driver: HandDriver, bus: Bus, clock: Clock, config: HandNodeConfig | None = None,
                 limits: HandLimits | None = None, channel_port=None) -> None:
        super().__init__(driver, bus, clock, config or HandNodeConfig())
        self.guard = HandGuard(limits)
        self.safety = SafetyLink(bus, self.guard.estop, clock, logging.getLogger("teleop.hand_node.safety"))
        self._frozen = False
        #: the hand side of the two-port passivity controller (``teleop.nodes.channel_ports``)
        self.channel_port = channel_port
        self.channels = JointStatePublisher(bus, topics.HAND_CHANNEL_STATES, svh.CHANNEL_FULL_NAMES)
        self.joints = JointStatePublisher(bus, topics.HAND_JOINT_STATES, svh.JOINT_FULL_NAMES)
        self.inbox = JointCommandInbox(bus, topics.HAND_COMMANDS, svh.CHANNEL_FULL_NAMES, "position", clock,
                                       self.config.command_timeout_s, logging.getLogger("teleop.hand_node"))
        self._poses = self._pose_sources() if self.config.publish_poses else []
        self._pose_encoder = layouts.PoseStampedEncoder("world")
        self.applied = 0
        self.clipped = 0
        self._applied_seq = 0
        self.last_target_rad: np.ndarray | None = None

    def _command(self, state, now_s: float) -> None:
        self.safety.poll()
        self.safety.publish(self.guard.check(state.channel_velocity_rad_s, state.channel_current_a,
                                             state.channel_torque_nm, now_s))
        port = self.channel_port
        if port is not None:
            port.observe(state, now_s)
        if self.guard.estop.latched:
            if not self._frozen:  # hold where the hand is now; ignore commands until a reset
                self._write(self.guard.freeze(state.channel_position_rad), now_s)
                self._frozen = True
            self._applied_seq = self.inbox.latest[2] if self.inbox.latest else 0
            return
        self._frozen = False
        if not self.inbox.fresh():
            self.stale_cycles += 1  # hold: the hand keeps the last target it was given
            return
        target, _, seq = self.inbox.latest
        if seq != self._applied_seq or (port is not None and port.catching_up):
            if port is not None:
                target = port.target(target)
            safe, events = self.guard.target(target, state.channel_position_rad, now_s)
            self.safety.publish(events)
            self.clipped += int(np.any(safe != target))
            self._write(safe, now_s)
            self._applied_seq = seq
            self.applied += 1

    def _write(self, target_rad, now_s: float) -> None:
        applied = self.driver.write(HandCommand(channel_target_rad=target_rad, stamp_s=now_s))
        self.last_target_rad = applied.values
        if self.channel_port is not None:
            self.channel_port.written(applied.values)

    def _publish(self, s) -> None:
        t = s.stamp_s
        self.channels.put(t, s.channel_position_rad, s.channel_velocity_rad_s, s.channel_current_a)
        # Joint effort: the torque estimate of each joint's master channel (mimics share it).
        joint_effort = _MASTER @ np.asarray(s.channel_torque_nm)
        self.joints.put(t, s.joint_position_rad, s.joint_velocity_rad_s, joint_effort)
        for pub, pose_of in self._poses:
            pub.put(self._pose_encoder.encode(*pose_of(), t))

    def _pose_sources(self) -> list:
        """(publisher, driver method) for the poses this driver has: ``object_pose`` and
        ``wrist_pose`` of a simulated scene (a scene without an object has no object pose)."""
        sources = []
        for key, attr in ((topics.OBJECT_POSE, "object_pose"), (topics.WRIST_POSE, "wrist_pose")):
            pose_of = getattr(self.driver, attr, None)
            if pose_of is None:
                continue
            try:
                pose_of()
            except Exception as exc:  # e.g. SimError: the scene has no object
                log.info("not publishing %s: %s", key, exc)
                continue
            sources.append((self.bus.publisher(key), pose_of))
        return sources

    def counters(self) -> dict:
        return {
            "cycles": self.cycles,
            "published": self.channels.count,
            "commands_received": self.inbox.received,
            "commands_applied": self.applied,
            "commands_clipped": self.clipped,
            "commands_rejected": self.inbox.rejects.total,
            "commands_shed": self.inbox.budget.shed,
            "stale_cycles": self.stale_cycles,
            "read_errors": self.read_errors.total,
            "estops": self.guard.estop.stops,
            "estop_latched": int(self.guard.estop.latched),
            "safety_rejected": self.safety.rejects.total,
        }

    def close(self) -> None:
        self.inbox.close()
        self.safety.close()
        if self.channel_port is not None:
            self.channel_port.close()
        self.driver.disconnect()
