"""The U-HEx exoskeleton over CAN: ``codec`` (the frames of ``hardware/uhex.dbc``, CRC),
``driver`` (``UHexCanExo``, registry name ``uhex-can``) and ``emulator`` (the device side,
driven by any simulated exoskeleton)."""

from hardware.uhex_can.driver import UHexCanConfig, UHexCanExo
from hardware.uhex_can.emulator import UHexEmulator

__all__ = ["UHexCanConfig", "UHexCanExo", "UHexEmulator"]
