"""Device abstraction: driver protocols, typed states and commands, device facts.

Imports nothing else of exograsp. Real drivers (SVH over serial, U-HEx over CAN) and their
wire-protocol emulators live here too; simulated drivers live in ``sim_backend``.
"""

from hardware.clock import Clock, SimClock, WallClock
from hardware.driver import Driver, DriverState, ExoDriver, HandDriver, SimulatedDevice
from hardware.errors import (
    ConnectionLostError,
    DriverNotFoundError,
    DriverStateError,
    HardwareError,
    InvalidCommandError,
)
from hardware.registry import (
    exo_driver_names,
    hand_driver_names,
    open_exo_driver,
    open_hand_driver,
)
from hardware.types import Applied, ExoCommand, ExoState, HandCommand, HandState, all_finite

__all__ = [
    "Applied", "Clock", "ConnectionLostError", "Driver", "DriverNotFoundError", "DriverState",
    "DriverStateError", "ExoCommand", "ExoDriver", "ExoState", "HandCommand", "HandDriver",
    "HandState", "HardwareError", "InvalidCommandError", "SimClock", "SimulatedDevice", "WallClock",
    "all_finite", "exo_driver_names", "hand_driver_names", "open_exo_driver", "open_hand_driver",
]
