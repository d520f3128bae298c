"""The teleop node: operator joints → hand targets, hand currents → operator torques.

Each ``step()`` (``rate_hz``, default 100 Hz as in the paper's teleoperation module, up
to 1 kHz, its low-level rate) runs::

    position:  q14 (EXO_JOINT_STATES) → calibration-normalised JointMapping → TargetFilter
               → q9 targets (HAND_COMMANDS)
    force:     i9 [A] (HAND_CHANNEL_STATES) → ForceReflection.joint_torques → tau9 [N m]
               → ForceReflection.operator_torques (gains) → tau14_des [N m] (FEEDBACK)
               → NullSpaceSolver with the U-HEx torque Jacobians J_f(q14)
               → tau5 [N m] (EXO_MOTOR_COMMANDS), rendering error (RENDERING)

Hot path. HAND_COMMANDS and EXO_MOTOR_COMMANDS go out every cycle; the monitoring topics
FEEDBACK and RENDERING every ``rate_hz / monitor_hz``-th cycle (STATUS at ``status_rate_hz``).
The state topics arrive at 200 Hz, so most 1 kHz cycles see no new input: the mapping of
q14 is recomputed only for a new exo sample (the target filter still steps every cycle),
and the force path (reflection, torque Jacobians, null-space solve) only for a new exo or
hand sample or a new fade-in factor; otherwise the previous cycle's torques are sent again
(the same function of the same inputs). Messages are encoded by preallocated
``codec.JointStateEncoder``s.

Safety. Each input stream has a ``Watchdog``; while either is older than its timeout the
feedback torques are zero, the hand command is held at the last target computed from
fresh data (published again each cycle), and an ``EVENTS`` message (``kind":"watchdog"``)
marks every change. ``STATUS`` (about 10 Hz) carries one JSON object: measured loop rate,
overruns (cycles that started later than ``overrun_factor`` periods after the previous
one), the exo-sample → hand-command latency (every sample since the last status, plus
p50/p99 over a window), watchdog states and reject counts.

Start-up and recovery. When both streams become fresh the hand targets start from the
hand's measured channel positions (the mapping's filter is reset there) and the feedback
fades in over ``feedback_ramp_s``, so the hand's catching-up currents are not reflected
as contact forces. A failing force path (e.g. a linkage pose without closure) zeroes the
feedback of that cycle and is counted (``law_errors``); the node keeps running.

``feedback_delay_s`` delays the force path (a FIFO of actuator commands) and
``feedback_loss`` drops its packets at random, to study the stability of the loop under a
delayed, lossy link.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, fields

import numpy as np

from hardware import svh, uhex
from hardware.clock import Clock
from hardware.errors import HardwareError
from hardware.uhex_kinematics import UHexKinematics
from teleop.bus import codec, topics
from teleop.errors import TeleopConfigError, TeleopError
from teleop.laws import TeleopLaws
from teleop.nodes.node import JointCommandInbox, JointStatePublisher, Node
from teleop.rate import whole_multiple

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TeleopNodeConfig:
    """Teleop node settings (defaults documented per field).

    - ``rate_hz``: loop rate (100 Hz, the paper's teleoperation module; ≤ 1000: 1 kHz holds
      on two idle cores, not on busy ones, see docs/session.md).
    - ``exo_timeout_s`` / ``hand_timeout_s``: watchdog timeouts of the two input streams
      (50 ms = 10 periods of the 200 Hz state topics).
    - ``status_rate_hz``: STATUS rate (10 Hz).
    - ``monitor_hz``: FEEDBACK and RENDERING rate (100 Hz; every cycle when ``rate_hz`` is
      not faster; else it must divide ``rate_hz``).
    - ``feedback``: force reflection on (True) or off (hand commands only).
    - ``feedback_gain``: scale on every reflection gain (1.0 = the law's gains); applied
      by ``TeleopLaws.default(feedback_gain=...)``, which ``exograsp.build`` calls.
    - ``feedback_delay_s``: injected delay of the force path (0).
    - ``feedback_loss``: probability that one cycle's force-path packet is lost (0; the
      exo keeps the last one that arrived), drawn from ``feedback_loss_seed`` (0).
    - ``feedback_ramp_s``: after start-up and after every watchdog recovery the feedback
      fades in linearly over this time (1 s): the hand is still catching up with the
      operator then, and its tracking currents are not contact forces.
    - ``overrun_factor``: a cycle that starts more than this many periods after the
      previous one counts as an overrun (1.5).
    - ``latency_window``: samples kept for the latency percentiles (1000).
    - ``force_wait_s``: at a period up to this (1 ms: 1 kHz) the force path waits a cycle rather
      than run in the one that maps a new exo sample (the two heaviest parts of a cycle; 0: never).
    """

    rate_hz: float = 100.0
    exo_timeout_s: float = 0.05
    hand_timeout_s: float = 0.05
    status_rate_hz: float = 10.0
    monitor_hz: float = 100.0
    feedback: bool = True
    feedback_gain: float = 1.0
    feedback_delay_s: float = 0.0
    feedback_loss: float = 0.0
    feedback_loss_seed: int = 0
    feedback_ramp_s: float = 1.0
    overrun_factor: float = 1.5
    latency_window: int = 1000
    force_wait_s: float = 0.001

    def __post_init__(self) -> None:
        if not (0 < self.rate_hz <= 1000):
            raise TeleopConfigError(f"TeleopNodeConfig.rate_hz: expected 0 < rate_hz <= 1000 Hz, got {self.rate_hz!r}")
        for name in ("exo_timeout_s", "hand_timeout_s", "status_rate_hz", "monitor_hz", "overrun_factor"):
            if not getattr(self, name) > 0:
                raise TeleopConfigError(f"TeleopNodeConfig.{name}: expected a value > 0, got {getattr(self, name)!r}")
        if self.monitor_hz < self.rate_hz and whole_multiple(self.rate_hz, self.monitor_hz) is None:
            raise TeleopConfigError(f"TeleopNodeConfig.monitor_hz: {self.monitor_hz:g} Hz must divide rate_hz = "
                                    f"{self.rate_hz:g} Hz (e.g. 100 for 1000)")
        if not (math.isfinite(self.feedback_gain) and self.feedback_gain >= 0):
            raise TeleopConfigError(f"TeleopNodeConfig.feedback_gain: expected a finite value >= 0, got {self.feedback_gain!r}")
        if not self.feedback_ramp_s >= 0:
            raise TeleopConfigError(f"TeleopNodeConfig.feedback_ramp_s: expected >= 0 s, got {self.feedback_ramp_s!r}")
        if not self.feedback_delay_s >= 0:
            raise TeleopConfigError(f"TeleopNodeConfig.feedback_delay_s: expected >= 0 s, got {self.feedback_delay_s!r}")
        if not 0 <= self.feedback_loss < 1:
            raise TeleopConfigError(f"TeleopNodeConfig.feedback_loss: expected 0 <= p < 1, got {self.feedback_loss!r}")

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def monitor_every(self) -> int:
        """FEEDBACK and RENDERING go out every this many cycles."""
        return 1 if self.monitor_hz >= self.rate_hz else whole_multiple(self.rate_hz, self.monitor_hz)


def _percentiles_ms(samples_s) -> dict:
    if not samples_s:
        return {"n": 0}
    a = np.sort(np.fromiter(samples_s, float, len(samples_s))) * 1e3 + 0.0  # + 0.0: no "-0.0" in lockstep
    return {"n": int(a.size), "p50": round(_quantile(a, 0.5), 4), "p99": round(_quantile(a, 0.99), 4),
            "max": round(float(a[-1]), 4)}


def _quantile(sorted_a: np.ndarray, q: float) -> float:
    """``np.percentile(a, 100 q)`` (linear interpolation) of an already sorted array, without
    its overhead (this runs inside a 1 kHz cycle): h = (n - 1) q, a[lo] + (h - lo)(a[lo+1] - a[lo])."""
    h = (sorted_a.size - 1) * q
    lo = int(h)
    hi = min(lo + 1, sorted_a.size - 1)
    return float(sorted_a[lo] + (h - lo) * (sorted_a[hi] - sorted_a[lo]))


class TeleopNode(Node):
    """Bilateral teleop node (see the module docstring). ``laws``: the control laws
    (``TeleopLaws``); ``kinematics``: the U-HEx torque Jacobians; ``timer``: wall time
    for the compute-time statistic only (never for control)."""

    name = "teleop"

    def __init__(self, bus, clock: Clock, config: TeleopNodeConfig | None = None, *, laws: "TeleopLaws | None" = None,
                 kinematics: UHexKinematics | None = None, timer=time.perf_counter) -> None:
        self.config = c = config or TeleopNodeConfig()
        self.clock, self.bus, self._timer = clock, bus, timer
        self.period_s = 1.0 / c.rate_hz
        self.kinematics = kinematics or UHexKinematics()
        self.laws = laws or TeleopLaws.default(feedback_gain=c.feedback_gain)
        logger = logging.getLogger("teleop.teleop_node")
        self.exo = JointCommandInbox(bus, topics.EXO_JOINT_STATES, uhex.JOINT_FULL_NAMES, "position", clock,
                                     c.exo_timeout_s, logger)
        self.hand = JointCommandInbox(bus, topics.HAND_CHANNEL_STATES, svh.CHANNEL_FULL_NAMES, "effort", clock,
                                      c.hand_timeout_s, logger)
        self._expired = {self.exo.key: True, self.hand.key: True}
        self._fresh_since_s: float | None = None
        self.hand_commands = JointStatePublisher(bus, topics.HAND_COMMANDS, svh.CHANNEL_FULL_NAMES)
        self.motor_commands = JointStatePublisher(bus, topics.EXO_MOTOR_COMMANDS, uhex.ACTUATOR_FULL_NAMES)
        self.feedback = JointStatePublisher(bus, topics.FEEDBACK, uhex.JOINT_FULL_NAMES)
        self.rendering = JointStatePublisher(bus, topics.RENDERING, uhex.ACTUATOR_FULL_NAMES)
        self._monitor_every = c.monitor_every
        self._waits = self.period_s <= c.force_wait_s + 1e-12
        #: (exo sequence, hand sequence, fade-in factor) of the force path's last result.
        self._force_key: tuple | None = None
        self._force_out = None
        self._status_pub = bus.publisher(topics.STATUS)
        self._events_pub = bus.publisher(topics.EVENTS)
        self._delay_line: deque = deque()
        self._zero5, self._zero14 = np.zeros(uhex.N_ACTUATORS), np.zeros(uhex.N_JOINTS)
        self._delay_out = (self._zero14, self._zero5, self._zero5)
        self._loss_rng = np.random.default_rng(c.feedback_loss_seed)
        self.feedback_lost = 0
        #: The last hand target computed from fresh data (None before the first).
        self.last_safe_target_rad: np.ndarray | None = None
        self.hand_command_state = "waiting"  # waiting | tracking | held
        self.tau_actuator_nm = self._zero5.copy()
        self.tau_operator_nm = self._zero14.copy()
        self.rendering_error_nm = self._zero5.copy()
        #: Cycles whose force path failed (the feedback is zero in those cycles).
        self.law_errors = codec.RejectCounter(logging.getLogger("teleop.teleop_node.laws"))
        self.cycles = 0
        self.overruns = 0
        self._last_step_s: float | None = None
        self._last_exo_seq = 0
        self._latency_new: list[float] = []
        self._latency_window: deque[float] = deque(maxlen=c.latency_window)
        self._compute_s: deque[float] = deque(maxlen=1000)
        self._status_period_s = 1.0 / c.status_rate_hz
        self._next_status_s = -math.inf
        self._status_cycles0, self._status_t0 = 0, None
        self.status: dict = {}

    # ------------------------------------------------------------------ the cycle
    def step(self) -> None:
        """One teleop cycle at ``clock.now_s()`` (never sleeps)."""
        t0 = self._timer()
        now_s = self.clock.now_s()
        if self._last_step_s is not None and now_s - self._last_step_s > self.config.overrun_factor * self.period_s:
            self.overruns += 1
        dt_s = self.period_s if self._last_step_s is None else max(now_s - self._last_step_s, 1e-6)
        self._last_step_s = now_s
        self.cycles += 1
        fresh = self._check_watchdogs(now_s)

        if fresh:
            q14_rad, exo_stamp_s, exo_seq = self.exo.latest
            if self._fresh_since_s is None:  # (re)start: the targets start where the hand is
                self._fresh_since_s = now_s
                if self.last_safe_target_rad is None:
                    self._start_from_hand_position()
            new_exo = exo_seq != self._last_exo_seq  # (this cycle maps it)
            target = self.laws.hand_command(q14_rad, dt_s, key=exo_seq)
            self.last_safe_target_rad = target
            self.hand_command_state = "tracking"
        elif self.last_safe_target_rad is not None:
            self._fresh_since_s = None
            target = self.last_safe_target_rad
            self.hand_command_state = "held"
        else:
            self._fresh_since_s = None
            target = None
        if target is not None:
            self.hand_commands.put(now_s, position=target)
            if fresh and new_exo:
                self._last_exo_seq = exo_seq
                latency_s = self.clock.now_s() - exo_stamp_s
                self._latency_new.append(latency_s)
                self._latency_window.append(latency_s)

        out = None
        if fresh and self.config.feedback:
            current_a, _, hand_seq = self.hand.latest
            key = (exo_seq, hand_seq, self._ramp(now_s))
            if key == self._force_key or (new_exo and self._waits and self._force_out is not None):
                out = self._force_out  # (the same inputs, or waiting a cycle: force_wait_s)
            else:
                try:
                    out = self._reflect(q14_rad, current_a, key[2])
                    self._force_key, self._force_out = key, out
                except (HardwareError, TeleopError, ValueError) as exc:  # e.g. a linkage pose without closure
                    self.law_errors.reject("force_reflection", f"{type(exc).__name__}: {exc}")
                    self._force_key = None
        if out is not None:
            if self.config.feedback_delay_s > 0:
                out = self._delayed(now_s, out)
        else:
            out, self._force_key, self._force_out = (self._zero14, self._zero5, self._zero5), None, None
            self._delay_line.clear()
            self._delay_out = out
        lost = self.config.feedback_loss > 0 and self._loss_rng.random() < self.config.feedback_loss
        self.feedback_lost += int(lost)
        self.tau_operator_nm, self.tau_actuator_nm, self.rendering_error_nm = out
        if not lost:  # a lost force packet: the exo re-applies the last one it got
            self.motor_commands.put(now_s, effort=self.tau_actuator_nm)
        if (self.cycles - 1) % self._monitor_every == 0:
            self.feedback.put(now_s, effort=self.tau_operator_nm)
            self.rendering.put(now_s, position=self.rendering_error_nm, effort=self.tau_actuator_nm)
        self._compute_s.append(self._timer() - t0)
        if now_s >= self._next_status_s:
            self._publish_status(now_s)

    def _start_from_hand_position(self) -> None:
        """Reset the mapping's filter to the hand's measured channel positions (the
        ``position`` of the newest HAND_CHANNEL_STATES); without a valid one it starts
        from the first mapped target."""
        try:
            q9_rad = self.hand.latest_values("position")
        except codec.CodecError as exc:
            self.hand.rejects.reject(self.hand.key, f"start-up position: {exc}")
            return
        if q9_rad is not None:
            self.laws.mapping.filter.reset(q9_rad)

    def _ramp(self, now_s: float) -> float:
        """Feedback fade-in factor in [0, 1] since the inputs became fresh."""
        ramp_s = self.config.feedback_ramp_s
        return 1.0 if ramp_s == 0 else min(max((now_s - self._fresh_since_s) / ramp_s, 0.0), 1.0)

    def _reflect(self, q14_rad: np.ndarray, current_a: np.ndarray, scale: float = 1.0):
        """(tau14 desired [N m], tau5 actuators [N m] within the limits, rendering error (5,) [N m])."""
        tau14 = scale * self.laws.operator_torques(current_a, q14_rad)
        tau5, err5 = self.laws.solve(tau14, q14_rad, self.kinematics.torque_jacobians(q14_rad))
        lim = self.kinematics.actuator_limit_nm
        return tau14, np.clip(tau5, -lim, lim), np.asarray(err5, dtype=float)

    def _delayed(self, now_s: float, value):
        """``value`` as it was ``feedback_delay_s`` ago (zeros until then)."""
        self._delay_line.append((now_s + self.config.feedback_delay_s, value))
        while self._delay_line and self._delay_line[0][0] <= now_s + 1e-9:
            self._delay_out = self._delay_line.popleft()[1]
        return self._delay_out

    def _check_watchdogs(self, now_s: float) -> bool:
        """True when both inputs are fresh; an EVENTS message on every change."""
        fresh = True
        for inbox in (self.exo, self.hand):
            expired = not inbox.fresh()
            if expired != self._expired[inbox.key]:
                self._expired[inbox.key] = expired
                if inbox.watchdog.feeds:  # no event for "nothing yet" at start-up
                    age_s = inbox.watchdog.age_s()
                    self._event(now_s, kind="watchdog", stream=inbox.key, expired=expired, age_s=round(age_s, 6))
                    if expired:
                        log.warning("%s is stale (%.3f s): feedback zero, hand held", inbox.key, age_s)
                    else:
                        log.info("%s is back", inbox.key)
            fresh = fresh and not expired
        return fresh

    # ------------------------------------------------------------------ output
    def _event(self, now_s: float, **fields_) -> None:
        payload = {"kind": fields_.pop("kind"), "stamp_s": round(now_s, 6), "source": self.name, **fields_}
        self._events_pub.put(codec.json_payload(payload))

    def _publish_status(self, now_s: float) -> None:
        self._next_status_s = now_s + self._status_period_s
        rate_hz = None
        if self._status_t0 is not None and now_s > self._status_t0:
            rate_hz = round((self.cycles - self._status_cycles0) / (now_s - self._status_t0), 2)
        self._status_t0, self._status_cycles0 = now_s, self.cycles
        watchdogs = {}
        for inbox in (self.exo, self.hand):
            age_s = inbox.watchdog.age_s()
            watchdogs[inbox.key.split("/")[1]] = {
                "expired": self._expired[inbox.key], "age_ms": round(age_s * 1e3, 3) if math.isfinite(age_s) else None,
                "expirations": inbox.watchdog.expirations, "timeout_ms": inbox.watchdog.timeout_s * 1e3}
        feedback = "off"
        if self.config.feedback:
            feedback = "zeroed" if any(self._expired.values()) else "on"
        self.status = {
            "node": self.name,
            "stamp_s": round(now_s, 6),
            "cycles": self.cycles,
            "rate_hz": rate_hz,
            "target_rate_hz": self.config.rate_hz,
            "overruns": self.overruns,
            "compute_ms": {"mean": round(1e3 * sum(self._compute_s) / len(self._compute_s), 4),  # (in Python:
                           "max": round(1e3 * max(self._compute_s), 4)},  # a status runs inside a 1 kHz cycle)
            "latency_ms": _percentiles_ms(self._latency_window),
            "latency_samples_ms": np.round(np.array(self._latency_new) * 1e3, 4).tolist(),
            "watchdogs": watchdogs,
            "hand_command": self.hand_command_state,
            "feedback": feedback,
            "tau_actuator_nm": [round(float(t), 5) for t in self.tau_actuator_nm],
            "rejected": self.exo.rejects.total + self.hand.rejects.total,
            "law_errors": self.law_errors.total,
        }
        self._latency_new = []
        self._status_pub.put(codec.json_payload(self.status))

    def counters(self) -> dict:
        return {"cycles": self.cycles, "overruns": self.overruns, "published": self.hand_commands.count,
                "rejected": self.exo.rejects.total + self.hand.rejects.total}

    def close(self) -> None:
        for inbox in (self.exo, self.hand):
            inbox.close()

