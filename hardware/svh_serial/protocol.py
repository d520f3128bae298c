"""SVH commands and their payloads (little-endian), and the controller parameter sets.

Payloads the host sends and the hand answers (``svh_protocol.md`` §2): feedback is
``int32 position [ticks], int16 current [mA]`` per channel; all-channel feedback is 9
positions then 9 currents; position and current settings are 10 float32 each; the
controller state is 6 uint16; firmware info is a 4-byte id, major, minor (uint16) and 48
bytes of text. Unpacking reads only the bytes it needs and raises ``ProtocolError`` when
a payload is shorter (the vendor reads 0 there: we never turn missing bytes into values).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import astuple, dataclass, replace

import numpy as np

from hardware.errors import HardwareError

N_CHANNELS = 9


class ProtocolError(HardwareError):
    """A reply that cannot be a valid SVH payload (too short, unknown command or channel)."""


class Cmd(enum.IntEnum):
    GET_CONTROL_FEEDBACK = 0x00
    SET_CONTROL_COMMAND = 0x01
    GET_CONTROL_FEEDBACK_ALL = 0x02
    SET_CONTROL_COMMAND_ALL = 0x03
    GET_POSITION_SETTINGS = 0x04
    SET_POSITION_SETTINGS = 0x05
    GET_CURRENT_SETTINGS = 0x06
    SET_CURRENT_SETTINGS = 0x07
    GET_CONTROLLER_STATE = 0x08
    SET_CONTROLLER_STATE = 0x09
    GET_ENCODER_VALUES = 0x0A
    SET_ENCODER_VALUES = 0x0B
    GET_FIRMWARE_INFO = 0x0C


#: Commands whose address nibble is a channel (0..8); the others use nibble 0.
CHANNEL_COMMANDS = frozenset({0x00, 0x01, 0x04, 0x05, 0x06, 0x07})


def _need(payload: bytes, n: int, what: str) -> None:
    if len(payload) < n:
        raise ProtocolError(f"{what}: expected at least {n} payload bytes, got {len(payload)}")


# ---------------------------------------------------------------------- feedback
def pack_feedback(position_ticks: int, current_ma: int) -> bytes:
    return struct.pack("<ih", position_ticks, current_ma)


def unpack_feedback(payload: bytes) -> tuple[int, int]:
    """(position [ticks], current [mA]) of one channel."""
    _need(payload, 6, "channel feedback")
    return struct.unpack_from("<ih", payload)


def pack_feedback_all(position_ticks, current_ma) -> bytes:
    return struct.pack("<9i9h", *(int(p) for p in position_ticks), *(int(c) for c in current_ma))


def unpack_feedback_all(payload: bytes) -> tuple[np.ndarray, np.ndarray]:
    """(positions (9,) [ticks], currents (9,) [mA]) as int64 arrays."""
    _need(payload, 54, "all-channel feedback")
    v = struct.unpack_from("<9i9h", payload)
    return np.array(v[:9], dtype=np.int64), np.array(v[9:], dtype=np.int64)


def pack_targets_all(target_ticks) -> bytes:
    return struct.pack("<9i", *(int(t) for t in target_ticks))


def unpack_targets_all(payload: bytes) -> np.ndarray:
    _need(payload, 36, "all-channel targets")
    return np.array(struct.unpack_from("<9i", payload), dtype=np.int64)


def pack_target(target_ticks: int) -> bytes:
    return struct.pack("<i", int(target_ticks))


def unpack_target(payload: bytes) -> int:
    _need(payload, 4, "channel target")
    return struct.unpack_from("<i", payload)[0]


# ---------------------------------------------------------------------- settings
class _TenFloats:
    """10 float32 in field order (both settings payloads)."""

    def pack(self) -> bytes:
        return struct.pack("<10f", *astuple(self))

    @classmethod
    def unpack(cls, payload: bytes):
        _need(payload, 40, cls.__name__)
        return cls(*struct.unpack_from("<10f", payload))


@dataclass(frozen=True)
class PositionSettings(_TenFloats):
    """Position controller of one channel: target range ``wmn..wmx`` [ticks], largest step
    ``dwmx`` [ticks per time base], ``ky``, time base ``dt`` [s], integrator limits, PID."""

    wmn: float
    wmx: float
    dwmx: float
    ky: float
    dt: float
    imn: float
    imx: float
    kp: float
    ki: float
    kd: float


@dataclass(frozen=True)
class CurrentSettings(_TenFloats):
    """Current controller of one channel: current limits ``wmn..wmx`` [mA], ``ky``, ``dt``
    [s], integrator limits, PI, PWM duty limits ``umn..umx`` (±255)."""

    wmn: float
    wmx: float
    ky: float
    dt: float
    imn: float
    imx: float
    kp: float
    ki: float
    umn: float
    umx: float


@dataclass(frozen=True)
class ControllerState:
    """Six uint16 (§3): fault and over-temperature flags (0x1F clears), ``pwm_reset`` (bit
    i = channel i running, bit 9 = the 12 V converter), ``pwm_active`` (= reset), and the
    position and current controllers' on flags."""

    pwm_fault: int = 0x1F
    pwm_otw: int = 0x1F
    pwm_reset: int = 0
    pwm_active: int = 0
    pos_ctrl: int = 0
    cur_ctrl: int = 0

    def pack(self) -> bytes:
        return struct.pack("<6H", *astuple(self))

    @classmethod
    def unpack(cls, payload: bytes) -> ControllerState:
        _need(payload, 12, "controller state")
        return cls(*struct.unpack_from("<6H", payload))


DCDC_BIT = 0x0200


@dataclass(frozen=True)
class FirmwareInfo:
    ident: str
    major: int
    minor: int
    text: str

    def pack(self) -> bytes:
        return struct.pack("<4sHH48s", self.ident.encode("ascii")[:4], self.major, self.minor,
                           self.text.encode("ascii")[:48])

    @classmethod
    def unpack(cls, payload: bytes) -> FirmwareInfo:
        _need(payload, 56, "firmware info")
        ident, major, minor, text = struct.unpack_from("<4sHH48s", payload)
        return cls(ident.decode("ascii", "replace").rstrip("\0"), major, minor,
                   text.decode("ascii", "replace").rstrip("\0"))


# ---------------------------------------------------------------------- defaults (§5)
_DWMX = (65000, 50000, 45000, 40000, 45000, 40000, 45000, 45000, 25000)
_POS_KP = (0.5, 0.5, 0.5, 0.8, 0.5, 0.8, 0.5, 0.5, 0.5)
_POS_KI = (0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_POS_KD = (400, 100, 40, 1000, 10, 1000, 100, 100, 100)
_CUR_MAX = (500, 500, 300, 350, 300, 350, 300, 300, 500)
_CUR_I = (25, 25, 25, 25, 25, 25, 10, 10, 4)
_CUR_KP = (0.6, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.7)
_CUR_KI = (10, 10, 10, 10, 10, 10, 25, 25, 60)

#: Homing speed: the reset position settings use ``dwmx * RESET_SPEED``.
RESET_SPEED = 0.2


@dataclass(frozen=True)
class ControllerParameters:
    """Position and current settings of the 9 channels (one firmware's parameter set)."""

    name: str
    position: tuple[PositionSettings, ...]
    current: tuple[CurrentSettings, ...]

    def reset_position(self, ch: int) -> PositionSettings:
        """The homing variant of channel ``ch``'s position settings (slower: dwmx × 0.2)."""
        return replace(self.position[ch], dwmx=self.position[ch].dwmx * RESET_SPEED)


def default_parameters() -> ControllerParameters:
    """The C++ driver's defaults (used when the firmware version is unknown)."""
    pos = tuple(PositionSettings(-1e6, 1e6, _DWMX[c], 1.0, 1e-3, -500, 500, _POS_KP[c], _POS_KI[c], _POS_KD[c])
                for c in range(N_CHANNELS))
    cur = tuple(CurrentSettings(-_CUR_MAX[c], _CUR_MAX[c], 0.405, 4e-6, -_CUR_I[c], _CUR_I[c], _CUR_KP[c],
                                _CUR_KI[c], -255, 255) for c in range(N_CHANNELS))
    return ControllerParameters("default", pos, cur)


def _set_1() -> ControllerParameters:
    """Sets 0.0 and 1.2: the defaults with ch1 current kp 0.6 and ch1 position ki 0."""
    d = default_parameters()
    pos, cur = list(d.position), list(d.current)
    pos[1] = replace(pos[1], ki=0.0)
    cur[1] = replace(cur[1], kp=0.6)
    return ControllerParameters("", tuple(pos), tuple(cur))


def _set_2_1() -> ControllerParameters:
    """Set 2.1 (second hardware version)."""
    d = default_parameters()
    big = {0, 1, 3, 5}
    pid = {0: (0.6, 0.1, 2000), 1: (0.6, 0.1, 2000), 2: (0.4, 0.36, 2400), 4: (0.4, 0.36, 2400),
           3: (0.2, 0.17, 1600), 5: (0.2, 0.17, 1600), 6: (0.6, 0.0, 2500), 7: (0.6, 0.0, 2500),
           8: (1.0, 0.36, 4000)}
    cur_max = (605, 605, 360, 688, 360, 350, 360, 360, 500)
    pos = tuple(replace(p, imn=-(2000 if c in big else 1000), imx=2000 if c in big else 1000,
                        kp=pid[c][0], ki=pid[c][1], kd=pid[c][2]) for c, p in enumerate(d.position))
    cur = tuple(CurrentSettings(-cur_max[c], cur_max[c], 0.405, 1e-5, -0.125, 0.125, 0.0, 1984, -248, 248)
                for c in range(N_CHANNELS))
    return ControllerParameters("2.1", pos, cur)


#: Parameter sets by firmware version (major, minor).
PARAMETER_SETS: dict[tuple[int, int], ControllerParameters] = {
    (0, 0): replace(_set_1(), name="0.0"),
    (1, 2): replace(_set_1(), name="1.2"),
    (2, 1): _set_2_1(),
}


def parameters_for_firmware(major: int, minor: int) -> ControllerParameters:
    """The parameter set for a firmware version: set 0.0 first, then the set of the same
    major with the largest minor ≤ ``minor`` (an exact match wins). Major 0 or above 5
    means "not connected": the C++ defaults."""
    if major == 0 or major > 5:
        return default_parameters()
    chosen = PARAMETER_SETS[(0, 0)]
    same_major = sorted(m for (ma, m) in PARAMETER_SETS if ma == major and m <= minor)
    if same_major:
        chosen = PARAMETER_SETS[(major, same_major[-1])]
    return chosen


#: Current warning limits [mA] (logged only).
CURRENT_WARNING_MA = (1800, 1800, 650, 1100, 650, 1100, 650, 650, 1000)
