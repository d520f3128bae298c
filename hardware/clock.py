"""Injected clocks: control loops read time from one of these, never from ``time`` directly.

``WallClock`` follows the monotonic system clock; ``SimClock`` is advanced explicitly by
whoever steps the simulation (lockstep mode), so a loop runs as fast as the CPU allows and
is deterministic.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_s(self) -> float:
        """Seconds since an arbitrary, fixed origin."""

    def sleep_until_s(self, t_s: float) -> None:
        """Block until ``now_s() >= t_s`` (a simulated clock jumps there)."""


class WallClock:
    """Monotonic wall time (``time.perf_counter``). ``sleep_until_s`` sleeps most of the way
    and spins the last ``spin_s`` (0.2 ms) for sub-millisecond accuracy under the normal
    scheduler, whose wake-ups come late by up to its timer slack; ``spin_s = 0`` for a
    ``SCHED_FIFO`` process, which wakes within tens of µs and whose spinning would count
    against the kernel's real-time budget (95 % of each CPU, then every real-time task
    stalls for the rest of the second)."""

    def __init__(self, spin_s: float = 2e-4) -> None:
        self.spin_s = float(spin_s)

    def now_s(self) -> float:
        return time.perf_counter()

    def sleep_until_s(self, t_s: float) -> None:
        spin_s = self.spin_s
        while True:
            remaining_s = t_s - time.perf_counter()
            if remaining_s <= 0.0:
                return
            if remaining_s > spin_s:
                time.sleep(remaining_s - spin_s)


class SimClock:
    """Simulated time, advanced by ``advance_s`` or ``sleep_until_s``; starts at ``start_s``."""

    def __init__(self, start_s: float = 0.0) -> None:
        self._t_s = float(start_s)

    def now_s(self) -> float:
        return self._t_s

    def advance_s(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError(f"SimClock cannot go back in time (dt_s={dt_s})")
        self._t_s += dt_s

    def sleep_until_s(self, t_s: float) -> None:
        self._t_s = max(self._t_s, float(t_s))
