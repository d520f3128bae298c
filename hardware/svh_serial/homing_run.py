"""Homing of the SVH against its hard stops (§4), channel by channel in ``RESET_ORDER``.

One channel: send its homing position settings (dwmx × 0.2), disable all, command the
far end of its position range in the stop's direction, enable it, and repeat that
command: each reply's current ``i`` is a *hit* when ``i <= f·wmn`` or ``i >= f·wmx``
(``f`` the channel's factor, ``wmn..wmx`` the current limits the hand last confirmed);
a hit adds one, a miss takes one off a positive count; ``homing_hits`` (10) hits in a
row mean the stop is reached at the last reported position ``P``. A position unchanged
for ``homing_stall_timeout_s`` fails the try. Then disable, move to ``P + idle_offset``
until within ``idle_tolerance_ticks`` (with a timeout, unlike the vendor's loop), disable
and restore the normal position settings. Each channel gets ``homing_tries`` tries.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from hardware.errors import HardwareError
from hardware.svh_serial.homing import RESET_ORDER, TickMap
from hardware.svh_serial.link import ReplyTimeoutError
from hardware.svh_serial.protocol import N_CHANNELS

log = logging.getLogger(__name__)


class HomingError(HardwareError):
    """A channel did not find its hard stop or its idle position."""


class SvhHoming:
    """``SvhHoming(driver).run() -> TickMap``; uses the driver's commands only."""

    def __init__(self, driver) -> None:
        self.drv = driver
        self.cfg = driver.config
        self.stop_ticks = np.zeros(N_CHANNELS, np.int64)
        self.duration_s: dict[int, float] = {}

    def run(self) -> TickMap:
        for ch in RESET_ORDER:
            t0 = time.perf_counter()
            errors = []
            for attempt in range(1, self.cfg.homing_tries + 1):
                try:
                    self.stop_ticks[ch] = self.home_channel(ch)
                    break
                except (HomingError, ReplyTimeoutError) as exc:  # a reply lost even after retries: try again
                    errors.append(str(exc))
                    log.warning("SVH homing channel %d, try %d: %s", ch, attempt, exc)
            else:
                raise HomingError(f"SVH channel {ch} not homed after {self.cfg.homing_tries} tries: {errors[-1]}")
            self.duration_s[ch] = time.perf_counter() - t0
            log.info("SVH channel %d homed: stop at %d ticks (%.2f s)", ch, self.stop_ticks[ch], self.duration_s[ch])
        return TickMap(self.drv.home_settings, self.stop_ticks)

    def home_channel(self, ch: int) -> int:
        drv, cfg, home = self.drv, self.cfg, self.drv.home_settings[ch]
        drv.send_settings(ch, position=drv.params.reset_position(ch))
        pos, cur = drv.position_settings[ch], drv.current_settings[ch]
        drv.disable_all()
        target = int(pos.wmx if home.direction > 0 else pos.wmn)
        drv.set_target(ch, target)
        drv.enable(ch)
        lo, hi = home.thresholds_ma(cur)
        hits, last_pos, still_since = 0, None, time.perf_counter()
        while hits < cfg.homing_hits:
            position, current = drv.set_target(ch, target)
            if current <= lo or current >= hi:
                hits += 1
            elif hits > 0:
                hits -= 1
            now = time.perf_counter()
            if position != last_pos:
                last_pos, still_since = position, now
            elif now - still_since > cfg.homing_stall_timeout_s:
                drv.disable_all()
                raise HomingError(f"channel {ch} did not move for {cfg.homing_stall_timeout_s} s and never "
                                  f"reached {cfg.homing_hits} current hits (thresholds {lo:.0f}/{hi:.0f} mA)")
        drv.disable_all()
        stop = int(last_pos)
        idle = stop + home.idle_offset
        drv.enable(ch)
        t0 = time.perf_counter()
        while True:
            position, _ = drv.set_target(ch, idle)
            if abs(idle - position) < cfg.idle_tolerance_ticks:
                break
            if time.perf_counter() - t0 > cfg.homing_idle_timeout_s:
                drv.disable_all()
                raise HomingError(f"channel {ch} did not reach its idle position {idle} ticks within "
                                  f"{cfg.homing_idle_timeout_s} s (at {position})")
        drv.disable_all()
        drv.send_settings(ch, position=drv.params.position[ch])
        return stop
