"""The SVH emulator's mechanics from the MuJoCo hand: the serial driver grasps simulated objects.

``SimHandPlant(sim_hand, stop_lo, stop_hi)`` is a plant for ``hardware.svh_serial.SvhEmulator``.
Its ``KinematicPlant`` keeps the position controller's reference and the hard stops (which
lie a few thousand ticks beyond the MuJoCo joint limits, where homing finds them); the
finger between the joint limits is the MuJoCo hand's. Per step, channel ``c``::

    q_cmd = (p_kin - base) * ticks2rad          the kinematic position as an angle [rad]
    SimHand target = q_cmd; advance(dt)          (its cascade holds currents within limits)
    position = base + q_mj / ticks2rad          when 0 <= q_cmd (the MuJoCo finger)
             = p_kin                            beyond the joint limit, toward the stop
    current  = the MuJoCo current (objects resist: it rises)   in free motion and grasping
             = the kinematic current                           against a hard stop

While the host homes (not every channel enabled) position and current are the
kinematic ones: the MuJoCo cascade saturates its current whenever it lags its target,
which homing would take for the hard stop.

``base`` = true stop + the channel's base offset (the emulator knows where its stops are).
``on_step()`` (e.g. the wrist's approach onto the object) is called every step once all
channels are enabled, i.e. after homing: the hand homes free of the object, as it must.
"""

from __future__ import annotations

import numpy as np

from hardware.svh_serial.homing import DEFAULT_HOME, HomeSettings
from hardware.svh_serial.plant import KinematicPlant
from hardware.types import HandCommand


class SimHandPlant:
    def __init__(self, sim_hand, stop_lo, stop_hi, home: tuple[HomeSettings, ...] = DEFAULT_HOME,
                 on_step=None, **kinematic_kw) -> None:
        self.hand = sim_hand
        self.kin = KinematicPlant(stop_lo, stop_hi, **kinematic_kw)
        stop = np.where([h.direction > 0 for h in home], self.kin.stop_hi, self.kin.stop_lo)
        self.ticks2rad = np.array([h.ticks2rad for h in home])
        self.base = stop + np.array([h.base_offset for h in home])
        self.on_step = on_step
        self.position_ticks = self.kin.position_ticks.copy()
        self.current_ma = np.zeros(len(home))
        # The fingers start where the encoder reads 0: put the MuJoCo hand there.
        self._q_cmd = (self.position_ticks - self.base) * self.ticks2rad
        self.hand.write(HandCommand(channel_target_rad=self._q_cmd))

    def step(self, dt_s: float, target_ticks, enabled, pos, cur) -> None:
        kin = self.kin
        kin.step(dt_s, target_ticks, enabled, pos, cur)
        q_cmd = (kin.position_ticks - self.base) * self.ticks2rad
        self.hand.write(HandCommand(channel_target_rad=q_cmd))
        homed = np.all(enabled)  # (a numpy bool: ~ is logical) homing enables one channel at a time
        if self.on_step is not None and homed:
            self.on_step()
        self.hand.advance(dt_s)
        s = self.hand.read()
        inside = homed & (q_cmd >= 0.0)
        at_stop = ~homed | (np.abs(kin.reference_ticks - kin.position_ticks) > 1.0)  # positions are whole ticks
        mj_ticks = self.base + np.trunc(s.channel_position_rad / self.ticks2rad).astype(np.int64)
        self.position_ticks = np.where(inside, mj_ticks, kin.position_ticks)
        i_lo, i_hi = np.array([c.wmn for c in cur]), np.array([c.wmx for c in cur])
        mj_ma = np.clip(1e3 * s.channel_current_a, i_lo, i_hi)
        self.current_ma = np.where(enabled, np.where(at_stop, kin.current_ma, mj_ma), 0.0)
