"""The Schunk SVH over its serial port: framing, protocol, driver, and an emulator.

``framing`` (frames, checksums, index, parser) · ``protocol`` (commands, payloads,
parameter sets) · ``homing`` (home settings, ticks ↔ rad) · ``homing_run`` (the homing
procedure) · ``link`` (reader thread, one writer) · ``config`` and ``driver`` (``SvhSerialHand``,
registry name ``svh-serial``) · ``plant`` and ``emulator`` (the device side on a pty).
"""

from hardware.svh_serial.driver import SvhSerialConfig, SvhSerialHand
from hardware.svh_serial.emulator import SvhEmulator
from hardware.svh_serial.plant import KinematicPlant, random_stops

__all__ = ["KinematicPlant", "SvhEmulator", "SvhSerialConfig", "SvhSerialHand", "random_stops"]
