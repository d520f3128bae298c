"""The two-port passivity controller on the nodes (``teleop.passivity_twoport``): the exo side
(``ExoChannelPort``, an ``ExoNode.port_controller``) and the hand side (``HandChannelPort``, a
``HandNode.channel_port``) send each other their cumulative energies on ENERGY_EXO and
ENERGY_HAND and each keeps its output within what the other side put in.

Ports: one per finger (``uhex.FINGERS``). The exo's is the finger's actuator; the hand's is the
sum over the finger's SVH channels (``CHANNEL_FINGER``; the finger spread counts with the index,
whose abduction drives it), with the contact torque estimated from the currents
(``ForceReflection.joint_torques``, the torque the operator is made to feel) as its force.

Power scaling. The reflection turns a channel torque ``tau`` into operator torques
``-g J^T tau``, so the exo's port power is ``g`` times the hand's (``g`` the finger's
reflection gain times ``feedback_gain``): energies cross the channel as ``E_exo = g E_hand``
(``power_scale``). Each side publishes in its own units; the receiver scales.

Link. The hand's energy leaves through a ``LinkEmulator`` with the session's injected feedback
delay and loss (those of the force path, ``teleop.feedback_delay_s`` / ``feedback_loss``; each
packet lost on its own draw); the exo's goes out undelayed, like the position path. Cumulative
energies only grow, so a late or lost packet only leaves the receiver a smaller budget.
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np

from hardware import all_finite, svh, uhex
from hardware.clock import Clock
from teleop.bus import topics
from teleop.errors import TeleopConfigError
from teleop.force_reflection import ForceReflection, ForceReflectionConfig
from teleop.nodes.node import JointCommandInbox, JointStatePublisher
from teleop.nodes.ports import PassivityPort
from teleop.passivity_twoport import MasterPort, SlavePort

#: The finger (``uhex.FINGERS`` index) of each SVH channel (``svh.CHANNEL_NAMES`` order).
CHANNEL_FINGER = (0, 0, 1, 1, 2, 2, 3, 4, 1)
#: How long a side's energy may be missing before its inbox counts as stale (status only:
#: a stale budget is only smaller, never unsafe) [s].
ENERGY_TIMEOUT_S = 0.1


def power_scale(gain, feedback_gain: float = 1.0) -> np.ndarray:
    """``g`` per finger (5,): exo energy per hand energy (reflection gains times
    ``feedback_gain``). A finger with ``g = 0`` reflects nothing: its exo side gets no budget
    (it has no torque to spend it on) and its hand side is not limited."""
    g = np.asarray(gain, dtype=float).reshape(-1) * float(feedback_gain)
    if g.shape != (uhex.N_ACTUATORS,) or not np.all(g >= 0) or not np.all(np.isfinite(g)):
        raise TeleopConfigError(f"two-port: the reflection gains times feedback_gain must be {uhex.N_ACTUATORS} "
                                f"finite values >= 0 (the channel's power scaling), got {g.tolist()}")
    return g


class LinkEmulator:
    """An emulated link: ``send(now_s, item)`` queues ``item``, lost with probability ``loss``
    (drawn from ``seed``, counted in ``lost``); ``arrived(now_s)`` gives what is ``delay_s`` old,
    oldest first."""

    def __init__(self, delay_s: float = 0.0, loss: float = 0.0, seed: int = 0) -> None:
        if not (delay_s >= 0 and 0 <= loss < 1):
            raise TeleopConfigError(f"LinkEmulator: needs delay_s >= 0 and 0 <= loss < 1, got {delay_s!r}, {loss!r}")
        self.delay_s, self.loss = float(delay_s), float(loss)
        self._rng = np.random.default_rng(seed)
        self._queue: deque = deque()
        self.sent = self.lost = 0

    @property
    def in_flight(self) -> int:
        return len(self._queue)

    def send(self, now_s: float, item) -> None:
        self.sent += 1
        if self.loss > 0 and self._rng.random() < self.loss:
            self.lost += 1
            return
        self._queue.append((now_s + self.delay_s, item))

    def arrived(self, now_s: float) -> list:
        out = []
        while self._queue and self._queue[0][0] <= now_s + 1e-9:
            out.append(self._queue.popleft()[1])
        return out


def _energy_inbox(bus, key: str, clock: Clock, side: str) -> JointCommandInbox:
    return JointCommandInbox(bus, key, uhex.ACTUATOR_FULL_NAMES, "position", clock, ENERGY_TIMEOUT_S,
                             logging.getLogger(f"teleop.{side}_node.energy"))


def _mj(x) -> list:
    return [round(float(v) * 1e3, 4) for v in x]


class ExoChannelPort(PassivityPort):
    """The exo side: ``PassivityPort`` (PASSIVITY stream, statistics) around a ``MasterPort``
    whose budget is the hand's received ``E_in`` (scaled by ``scale``, (5,)); publishes its
    own energies on ENERGY_EXO every ``energy_every`` calls."""

    def __init__(self, master: MasterPort, scale, bus, clock: Clock, publish_every: int = 10,
                 energy_every: int = 5) -> None:
        super().__init__(master.pc, bus, clock, publish_every)
        self.master, self.scale = master, np.asarray(scale, dtype=float)
        self.energy_every = max(1, int(energy_every))
        self.inbox = _energy_inbox(bus, topics.ENERGY_HAND, clock, "exo")
        self._energy_pub = JointStatePublisher(bus, topics.ENERGY_EXO, uhex.ACTUATOR_FULL_NAMES)
        self._cycles = 0

    def _remote_j(self) -> np.ndarray:
        latest = self.inbox.latest
        return np.zeros(self.master.n_ports) if latest is None else latest[0] * self.scale

    def filter(self, motor_position_rad, torque_nm, dt_s: float) -> np.ndarray:
        tau_nm = self.master.filter(motor_position_rad, torque_nm, self._remote_j(), dt_s)
        self._note_control()
        self._after_cycle()
        return tau_nm

    def observe(self, motor_position_rad, dt_s: float) -> None:
        self.master.observe(motor_position_rad, self._remote_j(), dt_s)
        self._after_cycle()

    def _after_cycle(self) -> None:
        super()._after_cycle()
        if self._cycles % self.energy_every == 0:
            m = self.master
            self._energy_pub.put(max(self.clock.now_s(), 0.0), position=m.energy_in_j,
                                 velocity=m.pc.observer.energy_out_j, effort=m.budget_j)
        self._cycles += 1

    def summary(self) -> dict:
        m = self.master
        return {**super().summary(), "two_port": {
            "budget_mj": _mj(m.budget_j), "received_in_mj": _mj(m.remote_in_j), "sent_in_mj": _mj(m.energy_in_j),
            "kept_mj": _mj(m.kept_j), "received": self.inbox.received, "published": self._energy_pub.count}}

    def close(self) -> None:
        self.inbox.close()


class HandChannelPort:
    """The hand side: a ``SlavePort`` over the 9 channels grouped per finger. The channel's
    port on this side is the one of a position-force channel (Artigas et al.): the position
    target it hands to the SVH's own position loop and the force it receives, so the power is
    ``F . d(target)/dt``, the target velocity, as in the exo's reflection (``J dq14/dt``); the
    SVH's position loop and the object are the remote device, passive by themselves.
    Each hand cycle ``observe(state, now_s)`` books the step (the target last ``written``,
    the contact torque measured when it was written: ``held_force``) and sends the energies every ``energy_every`` cycles through ``link``; ``target(q_cmd)``
    is the channel target to write, a step shortened where it would put more into the
    environment than the exo's received ``E_in`` (over ``scale``) allows; ``catching_up`` while
    a shortened target still has to follow the command."""

    def __init__(self, slave: SlavePort, scale, reflection: ForceReflectionConfig | None, bus, clock: Clock,
                 energy_every: int = 5, link: LinkEmulator | None = None) -> None:
        if slave.groups.shape != (svh.N_CHANNELS,) or slave.n_ports != uhex.N_ACTUATORS:
            raise TeleopConfigError("HandChannelPort: the slave port must group the 9 SVH channels into 5 fingers")
        self.slave, self.scale = slave, np.asarray(scale, dtype=float)
        self._torques = ForceReflection(np.zeros((svh.N_CHANNELS, uhex.N_JOINTS)), reflection).joint_torques
        self.clock, self.energy_every, self.link = clock, max(1, int(energy_every)), link or LinkEmulator()
        self.inbox = _energy_inbox(bus, topics.ENERGY_EXO, clock, "hand")
        self._energy_pub = JointStatePublisher(bus, topics.ENERGY_HAND, uhex.ACTUATOR_FULL_NAMES)
        self.calls = self.refused = 0
        self._written: np.ndarray | None = None
        self.limited_steps = np.zeros(uhex.N_ACTUATORS, dtype=int)

    @classmethod
    def for_hand(cls, scale, reflection: ForceReflectionConfig | None, bus, clock: Clock, enabled: bool = True,
                 energy_every: int = 5, link: LinkEmulator | None = None) -> "HandChannelPort":
        slave = SlavePort(uhex.N_ACTUATORS, enabled=enabled, groups=CHANNEL_FINGER, held_force=True)
        return cls(slave, scale, reflection, bus, clock, energy_every, link)

    @property
    def catching_up(self) -> bool:
        return bool(self.slave.limited.any())

    def observe(self, state, now_s: float) -> None:
        """Book the last step of the channel's hand-side port, ``(target written, contact torque)``."""
        i = np.asarray(state.channel_current_a, dtype=float)
        if self._written is not None and i.shape == (svh.N_CHANNELS,) and all_finite(i):
            self.slave.observe(self._written, self._torques(i))
        elif self._written is not None:  # a bad sample is not booked (the next valid one books the whole step)
            self.refused += 1
        if self.calls % self.energy_every == 0:
            s = self.slave
            self.link.send(now_s, (now_s, s.energy_in_j, s.energy_out_j, s.budget_j))
        for stamp_s, e_in, e_out, budget in self.link.arrived(now_s):
            self._energy_pub.put(max(stamp_s, 0.0), position=e_in, velocity=e_out, effort=budget)
        self.calls += 1

    def written(self, target_rad) -> None:
        """The channel target the driver really took (after the safety guard, or an e-stop's freeze)."""
        self._written = np.asarray(target_rad, dtype=float).copy()

    def target(self, q_cmd) -> np.ndarray:
        latest = self.inbox.latest
        e_exo = np.zeros(uhex.N_ACTUATORS) if latest is None else latest[0]
        remote = np.divide(e_exo, self.scale, out=np.full(uhex.N_ACTUATORS, np.inf), where=self.scale > 0)
        out = self.slave.position(q_cmd, self.slave.force, remote)
        self.limited_steps += self.slave.limited
        return out

    def summary(self) -> dict:
        s = self.slave
        return {"enabled": s.enabled, "calls": self.calls, "refused": self.refused,
                "energy_in_mj": _mj(s.energy_in_j), "energy_out_mj": _mj(s.energy_out_j), "budget_mj": _mj(s.budget_j),
                "received_in_mj": _mj(s.remote_in_j), "limited_steps": [int(n) for n in self.limited_steps],
                "received": self.inbox.received, "published": self._energy_pub.count,
                "link": {"sent": self.link.sent, "lost": self.link.lost}}

    def close(self) -> None:
        self.inbox.close()
