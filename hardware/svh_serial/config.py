"""``SvhSerialConfig``: the serial SVH driver's settings (``[hand.options]`` of a session spec)."""

from __future__ import annotations

from dataclasses import dataclass

from hardware import svh
from hardware.errors import HardwareError
from hardware.svh_serial.link import BAUDRATE
from hardware.svh_serial.protocol import N_CHANNELS


def _t(a) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class SvhSerialConfig:
    """The serial SVH. ``port``: its device (``/dev/ttyUSB0``, a pty, a udev symlink).
    ``reply_timeout_s``: wait for one reply; ``command_retries``: resends of a command
    whose reply was lost (not in the stream, whose next frame is the retry).
    ``connect_attempts``: tries of the connect sequence. ``stream_hz``: command/feedback
    round trips per second after homing (0: as fast as the link goes, ≈ 1.2 kHz);
    ``stream_window``: stream frames sent before their replies came (4: the next command
    does not wait for a slow reply; the vendor's driver never waits). ``lost_after_s``: no
    valid feedback this long and ``read`` raises. ``homing_*``: stall timeout, go-to-idle timeout, tries per channel,
    hits on the stop, idle tolerance [ticks]. ``current_limit_a``: force limits, the
    current controllers' ±limits [A] per channel (empty: the firmware's parameter set).
    ``torque_constant_nm_per_a``: joint torque per current. ``velocity_filter_s``: time
    constant of the velocity estimate. ``match_index``: a reply must carry its request's
    index (the hand copies it)."""

    port: str = "/dev/ttyUSB0"
    baudrate: int = BAUDRATE
    reply_timeout_s: float = 0.05
    command_retries: int = 3
    connect_attempts: int = 3
    stream_hz: float = 500.0
    stream_window: int = 4
    lost_after_s: float = 0.5
    homing_stall_timeout_s: float = 10.0
    homing_idle_timeout_s: float = 10.0
    homing_tries: int = 3
    homing_hits: int = 10
    idle_tolerance_ticks: int = 1000
    current_limit_a: tuple[float, ...] = ()
    torque_constant_nm_per_a: tuple[float, ...] = _t(svh.TORQUE_CONSTANT_NM_PER_A)
    velocity_filter_s: float = 0.01
    match_index: bool = True

    def __post_init__(self) -> None:
        if self.current_limit_a and (len(self.current_limit_a) != N_CHANNELS
                                     or any(not 0 < a < 5 for a in self.current_limit_a)):
            raise HardwareError(f"current_limit_a: expected {N_CHANNELS} limits in (0, 5) A, got {self.current_limit_a}")
        if self.reply_timeout_s <= 0 or self.lost_after_s <= 0 or self.stream_hz < 0:
            raise HardwareError("reply_timeout_s and lost_after_s must be > 0 and stream_hz >= 0")
