"""Homing settings of the SVH channels and the ticks ↔ rad map they define (§4).

Each channel is homed against one hard stop (``direction`` +1: the stop at the positive
tick end). With ``P`` the stop's position [ticks], the channel's range is
``[P + min_offset, P + max_offset]`` and its idle position ``P + idle_offset``. Then::

    ticks2rad = range_rad / (max_offset - min_offset) * (-direction)        [rad/tick]
    ticks(q)  = P + trunc(q / ticks2rad) + (max_offset if direction > 0 else min_offset)
    q(ticks)  = (ticks - P - base) * ticks2rad,    base = the same offset as above

so ``q = 0`` sits at one end of the range and ``q = range_rad`` at the other. The zero is
kept in software (no encoder-zero command is sent to the hand).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hardware.svh_serial.protocol import N_CHANNELS, CurrentSettings


@dataclass(frozen=True)
class HomeSettings:
    """One channel: stop direction, offsets from the stop [ticks], range [rad], and the
    fraction of the current limit that counts as "at the stop" (clamped to [0, 1])."""

    direction: int
    min_offset: int
    max_offset: int
    idle_offset: int
    range_rad: float
    reset_current_factor: float

    @property
    def ticks2rad(self) -> float:
        return self.range_rad / (self.max_offset - self.min_offset) * (-self.direction)

    @property
    def base_offset(self) -> int:
        return self.max_offset if self.direction > 0 else self.min_offset

    def thresholds_ma(self, cur: CurrentSettings) -> tuple[float, float]:
        """(low, high) currents [mA]: a reading ≤ low or ≥ high is a hit on the stop."""
        f = min(max(self.reset_current_factor, 0.0), 1.0)
        return f * cur.wmn, f * cur.wmx


def _h(direction, lo, hi, idle, range_rad, factor):
    return HomeSettings(direction, lo, hi, idle, range_rad, factor)


#: The C++ driver's defaults (``setDefaultHomeSettings``), channel order.
DEFAULT_HOME: tuple[HomeSettings, ...] = (
    _h(+1, -175000, -5000, -15000, 0.97, 0.75),
    _h(+1, -150000, -5000, -15000, 0.99, 0.75),
    _h(+1, -47000, -2000, -8000, 1.33, 0.75),
    _h(-1, 2000, 42000, 8000, 0.80, 0.75),
    _h(+1, -47000, -2000, -8000, 1.33, 0.75),
    _h(-1, 2000, 42000, 8000, 0.80, 0.75),
    _h(+1, -47000, -2000, -8000, 0.98, 0.75),
    _h(+1, -47000, -2000, -8000, 0.98, 0.75),
    _h(+1, -47000, -2000, -25000, 0.58, 0.40),
)

#: Reset(ALL) order of the channels.
RESET_ORDER: tuple[int, ...] = (3, 5, 1, 0, 8, 4, 2, 6, 7)


class TickMap:
    """ticks ↔ rad of the 9 channels once homed; ``stop_ticks`` (9,) are the found stops."""

    def __init__(self, home: tuple[HomeSettings, ...], stop_ticks) -> None:
        if len(home) != N_CHANNELS:
            raise ValueError(f"expected {N_CHANNELS} home settings, got {len(home)}")
        self.home = tuple(home)
        self.stop_ticks = np.asarray(stop_ticks, dtype=np.int64).copy()
        self.ticks2rad = np.array([h.ticks2rad for h in home])
        self.base = self.stop_ticks + np.array([h.base_offset for h in home], dtype=np.int64)
        self.min_ticks = self.stop_ticks + np.array([h.min_offset for h in home], dtype=np.int64)
        self.max_ticks = self.stop_ticks + np.array([h.max_offset for h in home], dtype=np.int64)
        self.idle_ticks = self.stop_ticks + np.array([h.idle_offset for h in home], dtype=np.int64)
        self.upper_rad = np.array([h.range_rad for h in home])

    def to_ticks(self, q_rad) -> np.ndarray:
        """(9,) int64 ticks of channel angles (9,) [rad] (truncated toward zero)."""
        return self.base + np.trunc(np.asarray(q_rad, float) / self.ticks2rad).astype(np.int64)

    def to_rad(self, ticks) -> np.ndarray:
        """(9,) [rad] of positions (9,) [ticks]; negative angles are reported as 0 (§4)."""
        return np.maximum((np.asarray(ticks, dtype=np.int64) - self.base) * self.ticks2rad, 0.0)

    def in_range(self, ticks) -> np.ndarray:
        t = np.asarray(ticks, dtype=np.int64)
        return (t >= self.min_ticks) & (t <= self.max_ticks)
