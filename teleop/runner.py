"""Step nodes in real time (wall clock, ``RateLimiter``) or in lockstep (``SimClock``).

Both runners use one base cycle ``dt_s`` (default: the shortest ``node.period_s``) and
step node ``i`` on every ``period_s_i / dt_s``-th cycle, in the order given, so a 1 kHz
hand node and a 100 Hz teleop node run the same schedule in both modes::

    cycle k: for each node with k % n_i == 0: node.step()      then wait / advance dt_s
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence

from hardware.clock import Clock, SimClock, WallClock

from teleop.errors import TeleopError
from teleop.nodes.node import Node
from teleop.rate import RateLimiter, RateStats, whole_multiple
from tqdm import tqdm


def schedule(nodes: Sequence[Node], dt_s: float | None = None) -> tuple[float, list[int]]:
    """``(dt_s, n_i)``: the base cycle and every node's period in base cycles."""
    if not nodes:
        raise TeleopError("nothing to run: pass at least one node")
    dt_s = min(n.period_s for n in nodes) if dt_s is None else float(dt_s)
    if not dt_s > 0:
        raise TeleopError(f"dt_s must be > 0, got {dt_s!r}")
    every = []
    for node in nodes:
        n = whole_multiple(node.period_s, dt_s)
        if n is None:
            raise TeleopError(
                f"node {node.name!r} has period {node.period_s} s, not a multiple of the base cycle "
                f"{dt_s} s: choose rates that divide each other (1000, 200, 100 Hz)"
            )
        every.append(n)
    return dt_s, every


def _step_due(nodes: Sequence[Node], every: list[int], k: int) -> None:
    """Cycle ``k``: step each node whose period (in base cycles) divides ``k``, in order."""
    for node, n in zip(nodes, every):
        if k % n == 0:
            node.step()


def run_lockstep(nodes: Sequence[Node], clock: SimClock, duration_s: float, dt_s: float | None = None,
                 on_cycle: Callable[[int], None] | None = None, progress: bool = False) -> int:
    """Run ``duration_s`` of simulated time as fast as the CPU allows; returns the cycles.

    After each cycle ``on_cycle(k)`` is called (if given), then ``clock`` advances by ``dt_s``.
    Deterministic when the nodes are (``LocalBus`` delivers synchronously)."""
    dt_s, every = schedule(nodes, dt_s)
    n_cycles = int(round(duration_s / dt_s))
    cycles = range(n_cycles)
    if progress:
        cycles = tqdm(cycles, desc="lockstep", unit="cycle", unit_scale=True)
    for k in cycles:
        _step_due(nodes, every, k)
        if on_cycle is not None:
            on_cycle(k)
        clock.advance_s(dt_s)
    return n_cycles


def run_realtime(nodes: Sequence[Node], stop: threading.Event, duration_s: float | None = None,
                 clock: Clock | None = None, dt_s: float | None = None,
                 on_cycle: Callable[[int], None] | None = None) -> RateStats:
    """Step ``nodes`` paced by a ``RateLimiter`` until ``stop`` is set or ``duration_s``
    passed (forever when None); returns the loop's period statistics. Exceptions from a
    node propagate (the caller closes the nodes)."""
    dt_s, every = schedule(nodes, dt_s)
    clock = clock or WallClock()
    limiter = RateLimiter(1.0 / dt_s, clock)
    t_end_s = clock.now_s() + duration_s if duration_s is not None else math.inf
    k = 0
    while not stop.is_set() and clock.now_s() < t_end_s:
        _step_due(nodes, every, k)
        if on_cycle is not None:
            on_cycle(k)
        k += 1
        limiter.sleep()
    return limiter.stats()
