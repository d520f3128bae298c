"""The U-HEx CAN frames of ``hardware/uhex.dbc``, encoded and decoded with cantools.

Every frame is 8 bytes and ends in a CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final XOR
0xFF) over the low byte of the frame id and bytes 0..6, so a frame corrupted on the way
or sent under the wrong id is detected (an end-to-end check above the bus's own CRC,
which a bridge or a software bus such as ``udp_multicast`` does not give).

``decode(frame_id, data)`` returns the physical values or raises ``FrameError`` with a
``reason`` (``unknown_id``, ``length``, ``crc``, ``range``) the driver counts by.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cantools

from hardware import uhex
from hardware.errors import HardwareError

DBC_PATH = Path(__file__).resolve().parent.parent / "uhex.dbc"

ENABLE, FAULT, TORQUE_CMD, HEARTBEAT = "UHEX_ENABLE", "UHEX_FAULT", "UHEX_TORQUE_CMD", "UHEX_HEARTBEAT"
JOINT_FRAMES = tuple(f"UHEX_JOINTS_{k}" for k in range(1, 6))
MOTOR_FRAMES = tuple(f"UHEX_MOTOR_{k}" for k in range(1, 6))
STATE_FRAMES = JOINT_FRAMES + MOTOR_FRAMES
TORQUE_SIGNALS = tuple(f"{f}_Torque" for f in uhex.FINGERS)

#: Heartbeat states and fault codes (the DBC's value tables).
BOOT, DISABLED, ENABLED, FAULTED = 0, 1, 2, 3
STATE_NAMES = {BOOT: "BOOT", DISABLED: "DISABLED", ENABLED: "ENABLED", FAULTED: "FAULT"}
FAULT_NAMES = {0: "NONE", 1: "OVERCURRENT", 2: "OVERTEMPERATURE", 3: "ENCODER", 4: "SUPPLY", 5: "HOST_TIMEOUT"}


class FrameError(HardwareError):
    """A CAN frame that is not a valid U-HEx frame; ``reason`` names why."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH))


def frame_id(name: str) -> int:
    return database().get_message_by_name(name).frame_id


def crc8(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, final XOR 0xFF."""
    crc = 0xFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _crc_of(fid: int, data: bytes) -> int:
    return crc8(bytes([fid & 0xFF]) + bytes(data[:7]))


def encode(name: str, values: dict) -> tuple[int, bytes]:
    """(frame id, 8 data bytes) of a frame; ``values`` without ``Crc`` (it is computed).
    cantools raises ``EncodeError`` for a value outside the signal's range."""
    msg = database().get_message_by_name(name)
    data = bytearray(msg.encode({**values, "Crc": 0}, strict=True))
    data[7] = _crc_of(msg.frame_id, data)
    return msg.frame_id, bytes(data)


def decode(fid: int, data: bytes) -> tuple[str, dict]:
    """(frame name, physical values without ``Crc``) of a received frame."""
    try:
        msg = database().get_message_by_frame_id(fid)
    except KeyError:
        raise FrameError("unknown_id", f"unknown U-HEx frame id 0x{fid:X}") from None
    if len(data) != msg.length:
        raise FrameError("length", f"{msg.name}: expected {msg.length} bytes, got {len(data)}")
    if data[7] != _crc_of(fid, data):
        raise FrameError("crc", f"{msg.name}: CRC 0x{data[7]:02X} does not match 0x{_crc_of(fid, data):02X}")
    values = msg.decode(bytes(data), decode_choices=False)
    values.pop("Crc")
    return msg.name, values
