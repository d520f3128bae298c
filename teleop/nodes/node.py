"""What every node shares: the ``Node`` interface and the inbox of a command topic.

A node owns one device (or one law) and talks to the others through the bus only.
``step()`` does one cycle at ``clock.now_s()`` and never sleeps; pacing belongs to
``teleop.runner`` (a ``RateLimiter`` on a wall clock, or lockstep on a ``SimClock``).
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod

import numpy as np

from hardware.clock import Clock
from hardware.driver import Driver, DriverState, SimulatedDevice
from hardware import HardwareError, all_finite

from teleop.bus import codec, topics
from teleop.bus import LocalBus, ZenohBus
from teleop.rate import whole_multiple
from teleop.watchdog import Watchdog

Bus = ZenohBus | LocalBus


class Node(ABC):
    """One cycle per ``step()``; ``period_s`` is the cycle the runner should keep."""

    name: str = "node"
    period_s: float

    @abstractmethod
    def step(self) -> None: ...

    def counters(self) -> dict:
        """Monotonic counters for logs and status (cycles, published, rejected, …)."""
        return {}

    def close(self) -> None:
        """Release what the node owns (publishers, subscriptions, the driver)."""


class DeviceNode(Node):
    """A node around one driver, one cycle per ``step()``::

        state = driver.read()
        every rate_hz/publish_hz cycles: self._publish(state)
        self._command(state, now_s)                      (apply the newest command or the safe one)
        driver.advance(period_s)                         (simulated devices only)

    A ``HardwareError`` from the driver (a device that stopped answering or vanished) never
    ends the loop: it is counted in ``read_errors`` (logged, rate-limited), the node puts the
    device in its safe state (``_safe_state``: exo torque zero; the hand holds its target)
    and tries again next cycle, so a device that comes back is used again.

    Subclasses set ``inbox`` (a ``JointCommandInbox``) and implement ``_publish`` and
    ``_command``; ``config`` needs ``rate_hz`` and ``publish_hz``."""

    def __init__(self, driver: Driver, bus: Bus, clock: Clock, config) -> None:
        self.config = config
        self.period_s = 1.0 / config.rate_hz
        self._publish_every = every_n_cycles(config.rate_hz, config.publish_hz, type(config).__name__)
        self.driver, self.bus, self.clock = ready(driver), bus, clock
        self.cycles = 0
        self.stale_cycles = 0
        self.last_state = None
        self.read_errors = codec.RejectCounter(logging.getLogger(f"teleop.{self.name}_node.driver"))

    def step(self) -> None:
        now_s = self.clock.now_s()
        try:
            state = self.driver.read()
            self.last_state = state
            if self.cycles % self._publish_every == 0:
                self._publish(state)
            self._command(state, now_s)
        except HardwareError as exc:
            self.read_errors.reject(type(exc).__name__, str(exc))
            self._safe_state(now_s)
            self.cycles += 1
            return
        if isinstance(self.driver, SimulatedDevice):
            self.driver.advance(self.period_s)
        self.cycles += 1

    @abstractmethod
    def _publish(self, state) -> None: ...

    @abstractmethod
    def _command(self, state, now_s: float) -> None: ...

    def _safe_state(self, now_s: float) -> None:
        """What the device gets in a cycle whose driver failed (default: nothing is sent, a
        position-controlled device holds its last target)."""


def ready(driver: Driver) -> Driver:
    """Bring ``driver`` to READY: connect if disconnected, then home (which may move it)."""
    if driver.state is DriverState.DISCONNECTED:
        driver.connect()
    if driver.state is DriverState.CONNECTED:
        driver.home()
    return driver


def every_n_cycles(rate_hz: float, publish_hz: float, what: str) -> int:
    """How many ``rate_hz`` cycles make one ``publish_hz`` period (an integer >= 1)."""
    if not (rate_hz > 0 and publish_hz > 0):
        raise ValueError(f"{what}: rate_hz and publish_hz must be > 0, got {rate_hz} and {publish_hz}")
    n = whole_multiple(rate_hz, publish_hz)
    if n is None:
        raise ValueError(
            f"{what}: publish_hz={publish_hz} must divide rate_hz={rate_hz} (e.g. 1000 and 200)"
        )
    return n


#: Commands a device node accepts per second at most: 1.25x the teleop node's highest rate
#: (1 kHz; a jittered 1 kHz stream is never shed), 12.5x the nominal 100 Hz.
MAX_COMMAND_RATE_HZ = 1.25 * topics.TELEOP_MAX_RATE_HZ
#: Commands accepted back to back before the rate budget applies.
COMMAND_BURST = 20
#: Payloads a command inbox keeps between two polls (a 1 kHz loop polls every 1 ms: a
#: 200 kHz flood before the transport drops any uncounted).
MAILBOX_CAPACITY = 200


class CommandBudget:
    """Token bucket: ``take(now_s)`` is True for at most ``burst`` commands at once and
    ``rate_hz`` per second on average (tokens ``b <- min(burst, b + rate_hz dt)``, one per
    command); a command without a token is shed before it is decoded, and counted."""

    def __init__(self, rate_hz: float = MAX_COMMAND_RATE_HZ, burst: int = COMMAND_BURST) -> None:
        if not (rate_hz > 0 and burst >= 1):
            raise ValueError(f"command budget: rate_hz must be > 0 and burst >= 1, got {rate_hz} and {burst}")
        self.rate_hz, self.burst = float(rate_hz), float(burst)
        self._tokens, self._t_s = float(burst), None
        self.shed = 0

    def take(self, now_s: float) -> bool:
        """One token for one command (False: shed, counted)."""
        return self.take_up_to(now_s, 1) == 1

    def take_up_to(self, now_s: float, n: int) -> int:
        """Tokens for up to ``n`` commands arrived together; the rest (``n`` minus the
        returned count) are shed and counted."""
        if self._t_s is not None:
            self._tokens = min(self.burst, self._tokens + self.rate_hz * max(now_s - self._t_s, 0.0))
        self._t_s = now_s
        k = min(n, int(self._tokens))
        self._tokens -= k
        self.shed += n - k
        return k


class JointCommandInbox:
    """Newest valid command of a JointState topic, validated on arrival.

    Payloads wait in a bus mailbox (the newest ``MAILBOX_CAPACITY``) until the loop reads
    ``latest`` or calls ``fresh()``/``poll()``: no node code runs on the transport's thread.
    A flood is shed before decoding: past ``budget`` (a ``CommandBudget``, 1 kHz and bursts
    of 20 by default) the oldest payloads of a poll are dropped and counted in ``budget.shed``
    (the newest is never the one shed), so a flood costs
    the node's loop almost nothing (past the mailbox's capacity per cycle the transport drops
    the oldest, uncounted).

    A command is valid when its ``field`` (``'position'`` or ``'effort'``) has one finite
    value per expected name, and its ``names`` are empty (values in ``names`` order) or
    exactly the expected names in any order (then reordered). Anything else is rejected
    with a message, counted in ``rejects`` and logged; the previous command stays.
    ``watchdog`` is fed on each valid command.
    """

    def __init__(self, bus: Bus, key: str, names: tuple[str, ...], field: str, clock: Clock,
                 timeout_s: float, logger: logging.Logger, budget: CommandBudget | None = None) -> None:
        self.key, self.names, self.field = key, tuple(names), field
        self.clock = clock
        self.budget = budget or CommandBudget()
        self.watchdog = Watchdog(timeout_s, clock)
        self.rejects = codec.RejectCounter(logger)
        self.received = 0
        self._latest: tuple[np.ndarray, float, int] | None = None
        self._latest_js: codec.JointStateArrays | None = None
        self._index = {n: i for i, n in enumerate(self.names)}
        self._sorted_names = sorted(self.names)
        self._box = bus.mailbox(key, MAILBOX_CAPACITY)

    @property
    def latest(self) -> tuple[np.ndarray, float, int] | None:
        """``(values (N,), stamp_s, sequence)`` of the newest valid command, or None."""
        self.poll()
        return self._latest

    def poll(self) -> None:
        """Take in the waiting payloads, oldest first; past the budget the oldest are shed."""
        for key, payload in self._box.drain(self._tokens_for):
            self._on_payload(key, payload)

    def _tokens_for(self, n: int) -> int:
        """How many of ``n`` waiting commands the budget admits now."""
        return self.budget.take_up_to(self.clock.now_s(), n)

    def _on_payload(self, key: str, payload: bytes) -> None:
        try:
            js = codec.decode_joint_state(payload)
            values = self._values(js, self.field)
        except codec.CodecError as exc:
            self.rejects.reject(key, str(exc))
            return
        self.received += 1
        self._latest = (values, js.stamp_s, self.received)
        self._latest_js = js
        self.watchdog.feed()

    def latest_values(self, field: str) -> np.ndarray | None:
        """Another field (e.g. ``'position'`` of a state topic read for its ``'effort'``) of
        the newest valid command, checked and ordered as ``field`` is; None before the first.
        ``CodecError`` when that field is not one finite value per name."""
        return None if self._latest_js is None else self._values(self._latest_js, field)

    def _values(self, js: codec.JointStateArrays, field: str) -> np.ndarray:
        values = getattr(js, field)
        n = len(self.names)
        if values.shape != (n,):
            raise codec.CodecError(f"{self.key}: expected {n} values in '{field}', got {values.size}")
        if js.names and js.names != self.names:  # the publishers' own order needs no reordering
            if sorted(js.names) != self._sorted_names:
                raise codec.CodecError(
                    f"{self.key}: names must be empty or exactly {', '.join(self.names)}; got {', '.join(js.names)}"
                )
            order = np.array([self._index[name] for name in js.names])
            reordered = np.empty(n)
            reordered[order] = values
            values = reordered
        if not all_finite(values):
            raise codec.CodecError(
                f"{self.key}: '{field}' entries {np.flatnonzero(~np.isfinite(values)).tolist()} "
                "are NaN or infinite"
            )
        return values

    def fresh(self) -> bool:
        """A valid command came within the watchdog timeout."""
        return self.latest is not None and not self.watchdog.expired()

    def close(self) -> None:
        self._box.close()


class JointStatePublisher:
    """Publishes JointStates with the fixed names of one topic; each combination of filled
    fields gets one ``codec.JointStateEncoder`` (laid out once, then stamp and values only)."""

    def __init__(self, bus: Bus, key: str, names: tuple[str, ...]) -> None:
        self.key, self.names = key, tuple(names)
        self._pub = bus.publisher(key)
        self._encoders: dict[tuple[bool, bool, bool], codec.JointStateEncoder] = {}

    @property
    def count(self) -> int:
        return self._pub.count

    def put(self, stamp_s: float, position=(), velocity=(), effort=()) -> None:
        """Publish one message; a field given as ``()`` (or any empty sequence) stays empty."""
        filled = (len(position) > 0, len(velocity) > 0, len(effort) > 0)
        encoder = self._encoders.get(filled)
        if encoder is None:
            fields = tuple(f for f, on in zip(("position", "velocity", "effort"), filled) if on)
            encoder = self._encoders[filled] = codec.JointStateEncoder(self.names, fields)
        self._pub.put(encoder.encode(stamp_s, position, velocity, effort))
