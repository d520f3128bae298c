"""The emulated SVH's mechanics: 9 motors between hard stops, position-current cascade.

Per channel, while enabled, the position controller's reference ``r`` [ticks] moves toward
the target ``w`` (clipped to the position settings' ``wmn..wmx``) at
``speed_gain_per_s * dwmx`` ticks/s; the finger follows, ``p = clip(r, stop_lo, stop_hi)``.
Against a stop the current rises with the lead of the reference over the finger,
``i = stiffness_ma_per_tick * (r - p)`` clipped to the current limits ``wmn..wmx`` (the lead
itself is capped where the current saturates); in free motion ``i = friction_ma *
sign(v)``. Disabled channels are limp (``r = p``, ``i = 0``). ``noise_ma``: Gaussian noise.

At power-on the incremental encoders read 0 wherever the fingers are: the stops lie at a
random offset (``random_stops``) and homing has to find them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hardware.svh_serial.homing import DEFAULT_HOME, HomeSettings
from hardware.svh_serial.protocol import N_CHANNELS, CurrentSettings, PositionSettings

#: Extra travel beyond the homing range to the far stop [ticks].
FAR_MARGIN_TICKS = 3000


def random_stops(rng: np.random.Generator, home: tuple[HomeSettings, ...] = DEFAULT_HOME):
    """(stop_lo (9,), stop_hi (9,)) [ticks] for fingers that start at a random point of
    their travel with the encoder at 0."""
    lo, hi = np.zeros(N_CHANNELS, np.int64), np.zeros(N_CHANNELS, np.int64)
    for c, h in enumerate(home):
        if h.direction > 0:  # homed at the upper stop; the lower stop is min_offset (and a margin) below
            travel = -h.min_offset + FAR_MARGIN_TICKS
            hi[c] = int(rng.uniform(0.1, 0.9) * travel)
            lo[c] = hi[c] - travel
        else:
            travel = h.max_offset + FAR_MARGIN_TICKS
            lo[c] = -int(rng.uniform(0.1, 0.9) * travel)
            hi[c] = lo[c] + travel
    return lo, hi


@dataclass
class KinematicPlant:
    stop_lo: np.ndarray
    stop_hi: np.ndarray
    speed_gain_per_s: float = 4.0
    stiffness_ma_per_tick: float = 0.2
    friction_ma: float = 30.0
    noise_ma: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        self.stop_lo = np.asarray(self.stop_lo, np.int64)
        self.stop_hi = np.asarray(self.stop_hi, np.int64)
        self.position_ticks = np.clip(np.zeros(N_CHANNELS, np.int64), self.stop_lo, self.stop_hi)
        self.reference_ticks = self.position_ticks.astype(float)
        self.current_ma = np.zeros(N_CHANNELS)
        self._rng = np.random.default_rng(self.seed)

    def step(self, dt_s: float, target_ticks: np.ndarray, enabled: np.ndarray,
             pos: tuple[PositionSettings, ...], cur: tuple[CurrentSettings, ...]) -> None:
        w = np.clip(target_ticks, [s.wmn for s in pos], [s.wmx for s in pos])
        speed = self.speed_gain_per_s * np.array([s.dwmx for s in pos])
        i_lo, i_hi = np.array([c.wmn for c in cur]), np.array([c.wmx for c in cur])
        p_old = self.position_ticks.astype(float)
        r = self.reference_ticks + np.clip(w - self.reference_ticks, -speed * dt_s, speed * dt_s)
        # The lead over the stop is capped where the current saturates (integrator limits).
        k = self.stiffness_ma_per_tick
        r = np.clip(r, self.stop_lo + i_lo / k, self.stop_hi + i_hi / k)
        p = np.clip(r, self.stop_lo, self.stop_hi)
        v = p - p_old
        i = np.where(r != p, k * (r - p), self.friction_ma * np.sign(v))
        i = np.clip(i + self._rng.normal(0.0, self.noise_ma, N_CHANNELS), i_lo, i_hi)
        self.reference_ticks = np.where(enabled, r, p_old)
        self.position_ticks = np.where(enabled, np.round(p), p_old).astype(np.int64)
        self.current_ma = np.where(enabled, i, 0.0)
