"""Fixed-rate loops on an injected clock, without bursts.

``RateLimiter.sleep()`` waits until the next tick ``t_k = t_(k-1) + period_s``. When the
loop body overran (the clock is already past the tick) it does not sleep and does not try
to catch up with several short periods: it counts an overrun and re-anchors the schedule
to now, ``t_k = now``. Statistics of the measured periods (time between two returns of
``sleep``) are kept over the last ``window`` periods.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from hardware.clock import Clock


@dataclass(frozen=True)
class RateStats:
    """Measured periods [s] over the window: mean, p99 of ``|period - period_s|``, max."""

    rate_hz: float
    cycles: int
    overruns: int
    mean_period_s: float
    p99_jitter_s: float
    max_period_s: float

    def as_dict(self) -> dict:
        """The fields, with None for the periods of a run too short to measure (JSON has no NaN)."""
        return {k: None if isinstance(v, float) and v != v else v for k, v in self.__dict__.items()}


class RateLimiter:
    """Pace a loop at ``rate_hz`` on ``clock`` (a ``WallClock`` or a ``SimClock``)."""

    def __init__(self, rate_hz: float, clock: Clock, window: int = 10_000) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.clock = clock
        self.overruns = 0
        self.cycles = 0
        #: Time left before the tick when ``sleep`` was called [s]; negative when late.
        self.slack_s = 0.0
        self._next_s = clock.now_s() + self.period_s
        self._last_s: float | None = None
        self._periods_s: deque[float] = deque(maxlen=window)

    @property
    def next_tick_s(self) -> float:
        return self._next_s

    def sleep(self) -> None:
        """Block until the next tick (or return at once, re-anchored, when late)."""
        now_s = self.clock.now_s()
        self.slack_s = self._next_s - now_s
        if self.slack_s >= 0.0:
            self.clock.sleep_until_s(self._next_s)
            tick_s = self._next_s
        else:
            self.overruns += 1
            tick_s = now_s
        self._next_s = tick_s + self.period_s
        self._record(self.clock.now_s())

    def _record(self, t_s: float) -> None:
        if self._last_s is not None:
            self._periods_s.append(t_s - self._last_s)
        self._last_s = t_s
        self.cycles += 1

    def stats(self) -> RateStats:
        p = np.asarray(self._periods_s, dtype=float)
        if p.size == 0:
            return RateStats(self.rate_hz, self.cycles, self.overruns, float("nan"), float("nan"), float("nan"))
        return RateStats(
            rate_hz=self.rate_hz,
            cycles=self.cycles,
            overruns=self.overruns,
            mean_period_s=float(p.mean()),
            p99_jitter_s=float(np.percentile(np.abs(p - self.period_s), 99)),
            max_period_s=float(p.max()),
        )


def whole_multiple(x: float, unit: float) -> int | None:
    """``x / unit`` as an integer >= 1 when it is one (to 1e-6), else None: how many base
    cycles make a slower loop's period, or publish periods a loop's cycles."""
    n = x / unit
    if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6:
        return None
    return int(round(n))
