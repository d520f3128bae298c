"""Every exograsp topic: key, ROS 2 type, rate, units, joint names and Zenoh QoS.

The QoS follows what each topic is for (``docs/bus.md`` gives the reasons):

- **commands** (move hardware): reliable, ``express`` (no batching), ``REAL_TIME``
  priority, congestion *drop*: a newer command supersedes an older one, and blocking would
  stall the teleop loop behind a slow link.
- **control-loop states** (read by the teleop node every cycle): best effort, drop,
  express, ``INTERACTIVE_HIGH``: the next sample is 5 ms away; late data is useless.
- **energy exchange** of the two-port (``ENERGY_EXO``, ``ENERGY_HAND``): as the control-loop
  states: the energies are cumulative and monotone, so a lost packet is covered by the next.
- **monitoring streams** (passivity, rendering, feedback, poses, status): best effort,
  drop, batched, ``DATA``: for recording and plots, never in the way of the loop.
- **events** (episode markers): reliable, congestion *block*, ``DATA_HIGH``: rare and each
  one matters to the recording.
- **e-stop**: reliable, congestion *block*, ``express``, ``REAL_TIME``: rare, and never
  dropped or delayed behind other traffic.

``priority`` is the name of a ``zenoh.Priority`` member, so this module does not import Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hardware import svh, uhex

from teleop.bus.codec import JOINT_STATE, POSE_STAMPED, STRING
from teleop.errors import BusError

EXO_JOINT_STATES = "exograsp/exo/joint_states"
EXO_MOTOR_STATES = "exograsp/exo/motor_states"
EXO_MOTOR_COMMANDS = "exograsp/exo/motor_commands"
HAND_JOINT_STATES = "exograsp/hand/joint_states"
HAND_CHANNEL_STATES = "exograsp/hand/channel_states"
HAND_COMMANDS = "exograsp/hand/commands"
PASSIVITY = "exograsp/teleop/passivity"
ENERGY_EXO = "exograsp/teleop/energy/exo"
ENERGY_HAND = "exograsp/teleop/energy/hand"
RENDERING = "exograsp/teleop/rendering"
FEEDBACK = "exograsp/teleop/feedback"
STATUS = "exograsp/teleop/status"
EVENTS = "exograsp/session/events"
ESTOP = "exograsp/safety/estop"
READY = "exograsp/session/ready"
CONTROL = "exograsp/session/control"
OBJECT_POSE = "exograsp/sim/object_pose"
WRIST_POSE = "exograsp/sim/wrist_pose"

STATE_RATE_HZ = 200.0
#: The command topics' nominal rate (the teleop node's default ``rate_hz``); the teleop
#: node runs at up to ``TELEOP_MAX_RATE_HZ``.
COMMAND_RATE_HZ = 100.0
TELEOP_MAX_RATE_HZ = 1000.0
#: The two-port's energy exchange (each side's cumulative energies, with the state samples).
ENERGY_RATE_HZ = STATE_RATE_HZ
#: Monitoring topics of the teleop loop (FEEDBACK, RENDERING; PASSIVITY by default).
MONITOR_RATE_HZ = 100.0


@dataclass(frozen=True)
class TopicSpec:
    """One topic. ``names``: the JointState names in order (empty for other types);
    ``units``: JointState field → unit (or ``'-'`` for an unused field); ``rate_hz`` 0 = on change."""

    key: str
    msg_type: str
    rate_hz: float
    description: str
    names: tuple[str, ...] = ()
    units: dict[str, str] = field(default_factory=dict)
    reliable: bool = False
    congestion_block: bool = False
    priority: str = "DATA"
    express: bool = False


_COMMAND = dict(reliable=True, congestion_block=False, priority="REAL_TIME", express=True)
_LOOP_STATE = dict(reliable=False, congestion_block=False, priority="INTERACTIVE_HIGH", express=True)
_MONITOR = dict(reliable=False, congestion_block=False, priority="DATA", express=False)
_EVENT = dict(reliable=True, congestion_block=True, priority="DATA_HIGH", express=False)
_ESTOP = dict(reliable=True, congestion_block=True, priority="REAL_TIME", express=True)

#: QoS of keys that are not in ``TOPICS`` (tools' own topics): reliable, drop, ``DATA``.
DEFAULT_QOS = dict(reliable=True, congestion_block=False, priority="DATA", express=False)

_SPECS = (
    TopicSpec(EXO_JOINT_STATES, JOINT_STATE, STATE_RATE_HZ,
              "operator finger joints as the U-HEx reconstructs them",
              uhex.JOINT_FULL_NAMES, {"position": "rad", "velocity": "rad/s", "effort": "-"}, **_LOOP_STATE),
    TopicSpec(EXO_MOTOR_STATES, JOINT_STATE, STATE_RATE_HZ,
              "U-HEx actuators: effort is the torque really applied",
              uhex.ACTUATOR_FULL_NAMES, {"position": "rad", "velocity": "rad/s", "effort": "N m"}, **_LOOP_STATE),
    TopicSpec(EXO_MOTOR_COMMANDS, JOINT_STATE, COMMAND_RATE_HZ,
              "desired U-HEx actuator torques (effort); position and velocity unused",
              uhex.ACTUATOR_FULL_NAMES, {"position": "-", "velocity": "-", "effort": "N m"}, **_COMMAND),
    TopicSpec(HAND_JOINT_STATES, JOINT_STATE, STATE_RATE_HZ,
              "all 20 SVH joints (mimics included); effort is the torque estimate of the master channel",
              svh.JOINT_FULL_NAMES, {"position": "rad", "velocity": "rad/s", "effort": "N m"}, **_MONITOR),
    TopicSpec(HAND_CHANNEL_STATES, JOINT_STATE, STATE_RATE_HZ,
              "the 9 SVH channels: effort is the motor current",
              svh.CHANNEL_FULL_NAMES, {"position": "rad", "velocity": "rad/s", "effort": "A"}, **_LOOP_STATE),
    TopicSpec(HAND_COMMANDS, JOINT_STATE, COMMAND_RATE_HZ,
              "SVH channel position targets (position); names empty or the 9 channel names in any order",
              svh.CHANNEL_FULL_NAMES, {"position": "rad", "velocity": "-", "effort": "-"}, **_COMMAND),
    TopicSpec(PASSIVITY, JOINT_STATE, MONITOR_RATE_HZ,
              "passivity observer/controller per actuator port",
              uhex.ACTUATOR_FULL_NAMES, {"position": "J (observed energy)", "velocity": "rad/s (port velocity)",
                                         "effort": "N m s/rad (injected damping)"}, **_MONITOR),
    TopicSpec(ENERGY_EXO, JOINT_STATE, ENERGY_RATE_HZ,
              "two-port channel, exo side, one port per finger (named by its actuator): cumulative energies "
              "at the actuators; the hand node's budget",
              uhex.ACTUATOR_FULL_NAMES, {"position": "J (E_in handed to the channel)", "velocity": "J (E_out)",
                                         "effort": "J (budget W)"}, **_LOOP_STATE),
    TopicSpec(ENERGY_HAND, JOINT_STATE, ENERGY_RATE_HZ,
              "two-port channel, hand side, one port per finger (its SVH channels): cumulative energies at the "
              "channels in the hand's own units; the exo node's budget after the power scaling",
              uhex.ACTUATOR_FULL_NAMES, {"position": "J (E_in handed to the channel)", "velocity": "J (E_out)",
                                         "effort": "J (budget W)"}, **_LOOP_STATE),
    TopicSpec(RENDERING, JOINT_STATE, MONITOR_RATE_HZ,
              "torque rendering: null-space residual and actuator command per port",
              uhex.ACTUATOR_FULL_NAMES, {"position": "N m (rendering error)", "velocity": "-",
                                         "effort": "N m (actuator command)"}, **_MONITOR),
    TopicSpec(FEEDBACK, JOINT_STATE, MONITOR_RATE_HZ,
              "desired operator joint torques from force reflection",
              uhex.JOINT_FULL_NAMES, {"position": "-", "velocity": "-", "effort": "N m"}, **_MONITOR),
    TopicSpec(STATUS, STRING, 10.0,
              "teleop status, one JSON object (counters, phase, rates)", **_MONITOR),
    TopicSpec(EVENTS, STRING, 0.0,
              'session events, one JSON object {"kind", "stamp_s", "episode", ...}', **_EVENT),
    TopicSpec(ESTOP, STRING, 0.0,
              'e-stop, one JSON object {"action": "stop" | "reset", "source", "reason"}; latched in the '
              "hand and exo nodes until a reset", **_ESTOP),
    TopicSpec(READY, STRING, 0.0,
              'start-up handshake, one JSON object {"node", "event": "ready", "configs", "seen"} '
              "repeated until the session acknowledges it", **_EVENT),
    TopicSpec(CONTROL, STRING, 0.0,
              'session to nodes, one JSON object: {"ack": [node, ...]} or {"start_operator": true}', **_EVENT),
    TopicSpec(OBJECT_POSE, POSE_STAMPED, STATE_RATE_HZ,
              "simulated object pose in the world frame [m]", **_MONITOR),
    TopicSpec(WRIST_POSE, POSE_STAMPED, STATE_RATE_HZ,
              "simulated wrist (hand flange) pose in the world frame [m]", **_MONITOR),
)

TOPICS: dict[str, TopicSpec] = {s.key: s for s in _SPECS}


def topic(key: str) -> TopicSpec:
    """The spec of ``key``; ``BusError`` listing the valid keys otherwise."""
    try:
        return TOPICS[key]
    except KeyError:
        raise BusError(f"unknown exograsp topic {key!r}; valid: {', '.join(TOPICS)}") from None


def qos(key: str) -> dict:
    """``reliable``, ``congestion_block``, ``priority``, ``express`` of ``key`` (``DEFAULT_QOS``
    for keys outside ``TOPICS``)."""
    spec = TOPICS.get(key)
    if spec is None:
        return dict(DEFAULT_QOS)
    return dict(reliable=spec.reliable, congestion_block=spec.congestion_block,
                priority=spec.priority, express=spec.express)
