"""Target smoothing for the hand commands: a first-order low-pass and a rate limit.

Low-pass (exact discretisation of ``tau * dy/dt = x - y``, ``tau = 1 / (2 pi f_c)``)::

    y[n] = y[n-1] + a * (x[n] - y[n-1]),    a = 1 - exp(-dt_s / tau)

so a unit step reaches ``1 - exp(-1)`` (63.2 %) after ``tau`` seconds for any ``dt_s``.

Rate limit (slew limit, per channel)::

    y[n] = y[n-1] + clip(x[n] - y[n-1], -r * dt_s, +r * dt_s)

``TargetFilter`` applies the low-pass, then the rate limit, so the output never moves
faster than ``rate_limit_rad_s``. State is per channel; the first sample initialises the
state to the input (no jump from zero) unless ``reset(x0)`` was called before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.config import dataclass_kwargs
from teleop.errors import TeleopConfigError


@dataclass(frozen=True)
class FilterConfig:
    """Smoothing of channel targets.

    ``cutoff_hz``: low-pass cut-off (default 8 Hz: tau ≈ 20 ms, well above the operator's
    few-Hz grasping motions, below the 50 Hz teleop Nyquist rate); ``None`` or ``0`` turns
    the low-pass off. ``rate_limit_rad_s``: maximum target speed (default 4 rad/s, about
    the SVH's fastest channel); ``None`` turns the limit off.
    """

    cutoff_hz: float | None = 8.0
    rate_limit_rad_s: float | None = 4.0

    def __post_init__(self) -> None:
        for name in ("cutoff_hz", "rate_limit_rad_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise TeleopConfigError(f"FilterConfig.{name}: expected a finite value >= 0 or None, got {value!r}")

    @classmethod
    def from_dict(cls, data: dict) -> "FilterConfig":
        return cls(**dataclass_kwargs(cls, data, error=TeleopConfigError))


def _check_dt(dt_s: float) -> float:
    dt_s = float(dt_s)
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise TeleopConfigError(f"dt_s: expected a finite time step > 0 [s], got {dt_s!r}")
    return dt_s


class _Stage:
    """A per-entry filter stage with state; the first sample (or ``reset(x0)``) initialises it."""

    def __init__(self) -> None:
        self.state: np.ndarray | None = None

    def reset(self, x0=None) -> None:
        self.state = None if x0 is None else np.array(x0, dtype=float)

    def step(self, x, dt_s: float, copy: bool = True) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        self.state = x.copy() if self.state is None else self._advance(self.state, x, _check_dt(dt_s))
        return self.state.copy() if copy else self.state  # (the state is a new array each step)

    def _advance(self, y: np.ndarray, x: np.ndarray, dt_s: float) -> np.ndarray:
        raise NotImplementedError


class LowPass(_Stage):
    """First-order low-pass on a vector; see the module docstring for the maths."""

    def __init__(self, cutoff_hz: float) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0):
            raise TeleopConfigError(f"LowPass: cutoff_hz must be finite and > 0, got {cutoff_hz!r}")
        super().__init__()
        self.tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)

    def _advance(self, y, x, dt_s):
        return y + (1.0 - math.exp(-dt_s / self.tau_s)) * (x - y)


class SlewLimiter(_Stage):
    """Rate limit on a vector: each entry moves at most ``rate_limit_rad_s * dt_s`` per step."""

    def __init__(self, rate_limit_rad_s: float) -> None:
        if not (math.isfinite(rate_limit_rad_s) and rate_limit_rad_s > 0):
            raise TeleopConfigError(f"SlewLimiter: rate_limit_rad_s must be finite and > 0, got {rate_limit_rad_s!r}")
        super().__init__()
        self.rate_limit_rad_s = float(rate_limit_rad_s)

    def _advance(self, y, x, dt_s):
        max_step = self.rate_limit_rad_s * dt_s
        return y + np.minimum(np.maximum(x - y, -max_step), max_step)  # (np.clip, at half its cost)


class TargetFilter:
    """Low-pass then rate limit, as configured by ``FilterConfig`` (either may be off)."""

    def __init__(self, config: FilterConfig | None = None) -> None:
        self.config = config or FilterConfig()
        c = self.config
        self._stages: list[LowPass | SlewLimiter] = []
        if c.cutoff_hz:
            self._stages.append(LowPass(c.cutoff_hz))
        if c.rate_limit_rad_s:
            self._stages.append(SlewLimiter(c.rate_limit_rad_s))

    def reset(self, x0=None) -> None:
        """Forget the state; with ``x0`` (e.g. the hand's measured position) start from it."""
        for stage in self._stages:
            stage.reset(x0)

    def step(self, x, dt_s: float) -> np.ndarray:
        """Filtered value of ``x`` (shape kept) after a step of ``dt_s`` seconds."""
        y = np.asarray(x, dtype=float)
        for stage in self._stages:
            y = stage.step(y, dt_s, copy=False)
        return y.copy()
