"""Safety limits, one place per device, and the latched e-stop.

Every limit of a device lives in one frozen dataclass whose defaults come from the device
facts in ``hardware`` (``HandLimits``, ``ExoLimits``); the guards enforce them in the hand
and exo nodes on every cycle, whatever a command says:

- hand (position-controlled): each channel target is clipped to the channel's range (and,
  when ``target_slew_rad_s`` is given, moves at most that fast from the last target); a
  measured channel speed above ``velocity_max_rad_s``, a current above ``current_max_a`` or
  an estimated torque above ``torque_max_nm`` for ``fault_cycles`` cycles stops it.
- exo (torque-controlled): torques are clipped to ``torque_max_nm``, a torque that pushes
  an actuator further beyond its position range is zeroed, and an actuator faster than
  ``velocity_max_rad_s`` (a runaway) or a non-finite encoder stops it.

``EStop`` is latched: ``trigger`` (the e-stop topic, the operator's key, a fault) holds it
until an explicit ``reset``. While latched the hand holds the position it had when the stop
came and the exo applies zero torque. Every action is an event (``kind: "safety"``) for
``exograsp/session/events``; a limit reports when it starts and when it stops acting (with
the number of cycles), not on every cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hardware import all_finite, svh, uhex
from hardware.uhex_config import UHexConfig

#: e-stop messages on ``exograsp/safety/estop`` (JSON): {"action": "stop" | "reset", "source", "reason"}
ESTOP_ACTIONS = ("stop", "reset")


def _or(value, default):
    return default if value is None else value


def _per_axis(value, n: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}")
    return arr


@dataclass(frozen=True)
class HandLimits:
    """SVH channel limits (9,): ``position_min_rad`` / ``position_max_rad`` (the channel ranges
    of ``hardware.svh``), ``velocity_max_rad_s`` measured speed (20 rad/s: faster is a fault),
    ``target_slew_rad_s`` (None: none, the teleop mapping already slews at 4 rad/s), ``current_max_a``
    (the firmware 2.3 limits), ``torque_max_nm`` (torque constant x current limit),
    ``fault_cycles`` (cycles over a limit before it stops, 5)."""

    position_min_rad: tuple[float, ...] = tuple(float(x) for x in svh.CHANNEL_LOWER_RAD)
    position_max_rad: tuple[float, ...] = tuple(float(x) for x in svh.CHANNEL_UPPER_RAD)
    velocity_max_rad_s: float | tuple[float, ...] = 20.0
    target_slew_rad_s: float | tuple[float, ...] | None = None
    current_max_a: tuple[float, ...] = tuple(float(x) for x in svh.CURRENT_LIMIT_A)
    torque_max_nm: tuple[float, ...] = tuple(float(x) for x in svh.CURRENT_LIMIT_A * svh.TORQUE_CONSTANT_NM_PER_A)
    fault_cycles: int = 5


@dataclass(frozen=True)
class ExoLimits:
    """U-HEx actuator limits (5,): ``torque_max_nm`` (``UHexConfig.actuator_limit_nm``),
    ``velocity_max_rad_s`` (30 rad/s: faster is a runaway), ``position_min_rad`` /
    ``position_max_rad`` (None: no range, the linkage's hard stops)."""

    torque_max_nm: tuple[float, ...] = field(default_factory=lambda: tuple(UHexConfig().actuator_limit_nm))
    velocity_max_rad_s: float | tuple[float, ...] = 30.0
    position_min_rad: float | tuple[float, ...] | None = None
    position_max_rad: float | tuple[float, ...] | None = None


class EStop:
    """The latched e-stop of one node. ``trigger`` / ``reset`` return the event to publish
    (``None`` when nothing changed: a second stop while stopped, a reset while running)."""

    def __init__(self, device: str) -> None:
        self.device = device
        self.latched = False
        self.stops = 0

    def trigger(self, stamp_s: float, source: str, reason: str = "") -> dict | None:
        if self.latched:
            return None
        self.latched, self.stops = True, self.stops + 1
        return safety_event(stamp_s, self.device, "estop", source=source, reason=reason)

    def reset(self, stamp_s: float, source: str) -> dict | None:
        if not self.latched:
            return None
        self.latched = False
        return safety_event(stamp_s, self.device, "reset", source=source)

    def handle(self, message: dict, stamp_s: float) -> dict | None:
        """Apply one e-stop topic message; ``ValueError`` for anything but a valid one."""
        if not isinstance(message, dict) or message.get("action") not in ESTOP_ACTIONS:
            raise ValueError(f"e-stop message: expected {{'action': one of {ESTOP_ACTIONS}, ...}}, got {message!r}")
        source = str(message.get("source", "topic"))
        if message["action"] == "stop":
            return self.trigger(stamp_s, source, str(message.get("reason", "")))
        return self.reset(stamp_s, source)


def safety_event(stamp_s: float, device: str, action: str, **fields) -> dict:
    return {"kind": "safety", "stamp_s": round(float(stamp_s), 6), "device": device, "action": action, **fields}


class _Edge:
    """Reports a limit when it starts acting and when it stops (with how many cycles)."""

    def __init__(self, device: str, action: str) -> None:
        self.device, self.action, self.cycles, self.total = device, action, 0, 0

    def update(self, active, stamp_s: float) -> list[dict]:
        if any(active):
            self.cycles += 1
            self.total += 1
            if self.cycles == 1:
                return [safety_event(stamp_s, self.device, self.action, state="start", axes=np.flatnonzero(active).tolist())]
            return []
        if self.cycles:
            event = safety_event(stamp_s, self.device, self.action, state="end", cycles=self.cycles)
            self.cycles = 0
            return [event]
        return []


class HandGuard:
    """Enforces ``HandLimits`` on the hand node's targets and watches its currents."""

    def __init__(self, limits: HandLimits | None = None) -> None:
        n, lim = svh.N_CHANNELS, limits or HandLimits()
        self.limits = lim
        self.lower = _per_axis(lim.position_min_rad, n, "HandLimits.position_min_rad")
        self.upper = _per_axis(lim.position_max_rad, n, "HandLimits.position_max_rad")
        self.speed = _per_axis(lim.velocity_max_rad_s, n, "HandLimits.velocity_max_rad_s")
        self.slew = _per_axis(_or(lim.target_slew_rad_s, math.inf), n, "HandLimits.target_slew_rad_s")
        self.current = _per_axis(lim.current_max_a, n, "HandLimits.current_max_a")
        self.torque = _per_axis(lim.torque_max_nm, n, "HandLimits.torque_max_nm")
        self.estop = EStop("hand")
        self.last_target_rad: np.ndarray | None = None
        self._last_s: float | None = None
        self._clip, self._slew = _Edge("hand", "position_limit"), _Edge("hand", "velocity_limit")
        self._over = np.zeros(n, dtype=int)
        self._limits = np.array([self.speed, self.current, self.torque])  # (3, n) for ``check``

    def target(self, requested_rad, measured_rad, stamp_s: float) -> tuple[np.ndarray, list[dict]]:
        """The target to write (9,) and the events: the request clipped and slewed, or the
        frozen position while the e-stop is latched."""
        if self.estop.latched:
            return self.last_target_rad, []
        req = np.asarray(requested_rad, dtype=float)
        clipped = np.clip(req, self.lower, self.upper)
        target = clipped
        if np.any(np.isfinite(self.slew)):
            start = np.asarray(measured_rad, dtype=float) if self.last_target_rad is None else self.last_target_rad
            step = self.slew * (0.0 if self._last_s is None else max(stamp_s - self._last_s, 0.0))
            target = start + np.clip(clipped - start, -step, step)
        events = self._clip.update(clipped != req, stamp_s) + self._slew.update(target != clipped, stamp_s)
        self.last_target_rad, self._last_s = target, stamp_s
        return target, events

    def freeze(self, measured_rad) -> np.ndarray:
        """The hold target when the e-stop latches: where the hand is now."""
        self.last_target_rad = np.clip(np.asarray(measured_rad, dtype=float), self.lower, self.upper)
        return self.last_target_rad

    def check(self, velocity_rad_s, current_a, torque_nm, stamp_s: float) -> list[dict]:
        """A speed, current or torque over its limit (or not finite) for ``fault_cycles``
        cycles latches the e-stop."""
        within = (np.abs((velocity_rad_s, current_a, torque_nm)) <= self._limits).all(axis=0)  # (NaN: not within)
        if within.all() and not self._over.any():  # the usual case, in a few numpy calls
            return []
        self._over = np.where(within, 0, self._over + 1)
        if np.any(self._over >= self.limits.fault_cycles):
            axes = np.flatnonzero(self._over >= self.limits.fault_cycles).tolist()
            event = self.estop.trigger(stamp_s, "hand", f"speed/current/torque over the limit on channels {axes}")
            return [event] if event else []
        return []


class ExoGuard:
    """Enforces ``ExoLimits`` on the exo node's torques."""

    def __init__(self, limits: ExoLimits | None = None) -> None:
        n, lim = uhex.N_ACTUATORS, limits or ExoLimits()
        self.limits = lim
        self.torque = _per_axis(lim.torque_max_nm, n, "ExoLimits.torque_max_nm")
        self.speed = _per_axis(lim.velocity_max_rad_s, n, "ExoLimits.velocity_max_rad_s")
        self.lower = _per_axis(_or(lim.position_min_rad, -math.inf), n, "ExoLimits.position_min_rad")
        self.upper = _per_axis(_or(lim.position_max_rad, math.inf), n, "ExoLimits.position_max_rad")
        self.estop = EStop("exo")
        self._clip, self._range = _Edge("exo", "torque_limit"), _Edge("exo", "position_limit")

    def torque_nm(self, requested_nm, q_rad, v_rad_s, stamp_s: float) -> tuple[np.ndarray, list[dict]]:
        """The torques to write (5,) and the events; zero while the e-stop is latched (axis by
        axis in scalars: numpy's clip and where cost more than the law on 5 values)."""
        q, v = (np.asarray(x, dtype=float).tolist() for x in (q_rad, v_rad_s))
        events, fast = [], [i for i, (x, s) in enumerate(zip(v, self.speed.tolist())) if abs(x) > s]
        if not (all_finite(q) and all_finite(v)):
            event = self.estop.trigger(stamp_s, "exo", "non-finite encoder reading")
            events += [event] if event else []
        elif fast:
            event = self.estop.trigger(stamp_s, "exo", f"actuators {fast} faster than the velocity limit")
            events += [event] if event else []
        if self.estop.latched:
            return np.zeros(uhex.N_ACTUATORS), events
        rows = []
        for r, lim, x, lo, hi in zip(np.asarray(requested_nm, dtype=float).tolist(), self.torque.tolist(), q,
                                     self.lower.tolist(), self.upper.tolist()):
            t = min(max(r, -lim), lim)
            out = (x > hi and t > 0) or (x < lo and t < 0)
            rows.append((0.0 if out else t, abs(r) > lim, out))
        tau, over, outward = zip(*rows)
        events += self._clip.update(over, stamp_s) + self._range.update(outward, stamp_s)
        return np.array(tau), events
