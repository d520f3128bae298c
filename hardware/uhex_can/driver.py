"""``UHexCanExo``: the U-HEx over CAN (driver name ``uhex-can``), frames of ``uhex.dbc``.

connect(): open the python-can bus (``interface``, ``channel``, ``bitrate``), start the
receiver thread, wait for the device's heartbeat. home(): clear a latched fault, enable
the actuators, wait for ENABLED and a complete state sample, then send zero torque.

Receiver thread: every frame is decoded (``codec.decode``: id, length, CRC) and checked;
a bad one is counted by reason in ``rejects`` and dropped. The 10 state frames of one
sample (5 joint, 5 motor frames with one ``Sample`` counter) are assembled and published
together; a frame of a sample older than the last published one arrived out of order and
is dropped (counted ``stale``). Heartbeats set ``device_state``; a fault frame or a FAULT
heartbeat latches ``fault`` and the driver at once sends zero torque.

read()/write() raise ``ConnectionLostError`` when the heartbeat or the state is older than
its timeout or the bus is down, and ``DeviceFaultError`` while the device is faulted
(write() sends zero torque first). Joint velocities are the filtered differences of the
joint angles over the samples' spacing (``Sample`` steps / the heartbeat's ``StateRate``); motor torque is
``torque_constant_nm_per_a * current``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass

import can
import numpy as np

from hardware import uhex
from hardware.clock import Clock, WallClock
from hardware.driver import ExoDriver
from hardware.errors import ConnectionLostError, DeviceFaultError, HardwareError
from hardware.types import Applied, ExoCommand, ExoState, check_exo_torques
from hardware.uhex_can import codec

log = logging.getLogger(__name__)

#: Plausible joint angles: the worn range widened by this margin [rad]; beyond: rejected.
RANGE_MARGIN_RAD = 0.35


@dataclass(frozen=True)
class UHexCanConfig:
    """``interface``/``channel``/``bitrate``: the python-can bus (``socketcan`` ``can0`` at
    1 Mbit/s; ``udp_multicast`` with a multicast group as channel for emulators).
    ``udp_port``: udp_multicast's UDP port (0: python-can's default).
    ``heartbeat_timeout_s`` / ``state_timeout_s``: older means lost.
    ``connect_timeout_s``: wait for the first heartbeat and for ENABLED.
    ``actuator_limit_nm``: torque clip per actuator (≤ 0.511, the DBC's range).
    ``torque_constant_nm_per_a``: actuator torque per motor current.
    ``velocity_filter_s``: time constant of the joint velocity estimate."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    udp_port: int = 0
    heartbeat_timeout_s: float = 0.5
    state_timeout_s: float = 0.5
    connect_timeout_s: float = 2.0
    actuator_limit_nm: tuple[float, ...] = (0.4,) * uhex.N_ACTUATORS
    torque_constant_nm_per_a: tuple[float, ...] = (0.1,) * uhex.N_ACTUATORS
    velocity_filter_s: float = 0.01

    def __post_init__(self) -> None:
        lim = np.asarray(self.actuator_limit_nm, float)
        if lim.shape != (uhex.N_ACTUATORS,) or np.any(lim <= 0) or np.any(lim > 0.511):
            raise HardwareError(f"actuator_limit_nm: expected 5 limits in (0, 0.511] N m (the DBC's range), "
                                f"got {self.actuator_limit_nm}")


def open_bus(interface: str, channel: str, bitrate: int, udp_port: int = 0) -> can.BusABC:
    """A python-can bus; ``HardwareError`` naming the interface and channel when it fails."""
    kwargs = {"port": udp_port} if udp_port else {}
    try:
        return can.Bus(interface=interface, channel=channel, bitrate=bitrate, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        raise HardwareError(
            f"cannot open CAN interface {interface!r} channel {channel!r} at {bitrate} bit/s: {exc}; "
            "check that the interface is up (ip link set can0 up type can bitrate 1000000, docs/devices.md)"
        ) from None


def sample_newer(a: int, b: int) -> bool:
    """Sample counter ``a`` is after ``b`` (mod 256, within half the range)."""
    return 0 < (a - b) % 256 < 128


class UHexCanExo(ExoDriver):
    """See the module docstring. ``UHexCanExo(config, clock=None)``."""

    name = "uhex-can"

    def __init__(self, config: UHexCanConfig | None = None, clock: Clock | None = None) -> None:
        super().__init__()
        self.config = cfg = config or UHexCanConfig()
        self.clock = clock or WallClock()
        self._limit = np.asarray(cfg.actuator_limit_nm, float)
        self._kt = np.asarray(cfg.torque_constant_nm_per_a, float)
        self._own_ids = {codec.frame_id(codec.TORQUE_CMD), codec.frame_id(codec.ENABLE)}
        self._state_ids = {codec.frame_id(n): n for n in codec.STATE_FRAMES}
        self.bus: can.BusABC | None = None
        self.rejects: Counter = Counter()
        self.device_state: int | None = None
        self.fault: tuple[int, int] | None = None  # (code, actuator bitmask)
        self.command_timeouts = 0
        self.samples = 0
        self.heartbeats = 0
        self.latest_sample: int | None = None  # the Sample counter of the newest state
        self.state_hz: float | None = None  # the device's sample rate, from its heartbeat
        self.lost_reason: str | None = None
        self._lock = threading.Lock()
        self._pending: dict[int, dict[str, dict]] = {}
        self._last_sample: int | None = None
        self._latest: ExoState | None = None
        self._heartbeat_s: float | None = None
        self._hb_counter: int | None = None
        self._q_prev: np.ndarray | None = None
        self._qd = np.zeros(uhex.N_JOINTS)
        self._tx_counter = 0
        self._stop = threading.Event()
        self._rx: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def _do_connect(self) -> None:
        cfg = self.config
        self.bus = open_bus(cfg.interface, cfg.channel, cfg.bitrate, cfg.udp_port)
        self.lost_reason, self.fault, self.device_state, self._heartbeat_s = None, None, None, None
        self._stop.clear()
        self._rx = threading.Thread(target=self._rx_loop, name="uhex-rx", daemon=True)
        self._rx.start()
        if not self._wait(lambda: self._heartbeat_s is not None, cfg.connect_timeout_s):
            self._close_bus()
            raise ConnectionLostError(
                f"no U-HEx heartbeat on {cfg.interface} {cfg.channel} within {cfg.connect_timeout_s} s; "
                "is the exoskeleton powered and on this bus, at this bitrate?"
            )

    def _do_home(self) -> None:
        cfg = self.config
        seen = self.heartbeats
        self._send_enable(True, clear_fault=True)
        # An ENABLED heartbeat after the request: any fault frame before it is history.
        ok = self._wait(lambda: self.heartbeats > seen and self.device_state == codec.ENABLED, cfg.connect_timeout_s)
        if ok:
            self.fault = None
            ok = self._wait(lambda: self._latest is not None and self.fault is None, cfg.connect_timeout_s)
        if not ok:
            state = codec.STATE_NAMES.get(self.device_state, self.device_state)
            raise DeviceFaultError(f"the U-HEx did not become ENABLED within {cfg.connect_timeout_s} s "
                                   f"(state {state}, fault {self._fault_text()})")
        self._send_torque(np.zeros(uhex.N_ACTUATORS))

    def _do_disconnect(self) -> None:
        try:
            if self.lost_reason is None and self.bus is not None:
                self._send_torque(np.zeros(uhex.N_ACTUATORS))
                self._send_enable(False)
        except ConnectionLostError as exc:
            log.warning("U-HEx: could not disable the actuators: %s", exc)
        finally:
            self._close_bus()

    def _close_bus(self) -> None:
        self._stop.set()
        if self._rx is not None:
            self._rx.join(timeout=1.0)
            self._rx = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    @staticmethod
    def _wait(pred, timeout_s: float) -> bool:
        t_end = time.perf_counter() + timeout_s
        while not pred():
            if time.perf_counter() > t_end:
                return False
            time.sleep(2e-3)
        return True

    # ------------------------------------------------------------------ TX
    def _send(self, name: str, values: dict) -> None:
        fid, data = codec.encode(name, values)
        try:
            self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False), timeout=0.01)
        except (can.CanError, OSError, AttributeError) as exc:
            self.lost_reason = f"bus down: {exc}"
            raise ConnectionLostError(f"U-HEx on {self.config.interface} {self.config.channel}: {self.lost_reason}") from None

    def _send_enable(self, enable: bool, clear_fault: bool = False) -> None:
        self._tx_counter = (self._tx_counter + 1) % 256
        self._send(codec.ENABLE, {"Enable": int(enable), "ClearFault": int(clear_fault), "Counter": self._tx_counter})

    def _send_torque(self, tau_nm: np.ndarray) -> None:
        self._tx_counter = (self._tx_counter + 1) % 256
        values = {s: float(np.round(t, 3)) for s, t in zip(codec.TORQUE_SIGNALS, tau_nm)}
        self._send(codec.TORQUE_CMD, {**values, "Counter": self._tx_counter % 16})

    # ------------------------------------------------------------------ RX
    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.02)
            except (can.CanError, OSError, ValueError) as exc:
                self.lost_reason = f"bus down: {exc}"
                log.error("U-HEx: %s", self.lost_reason)
                return
            if msg is None or msg.arbitration_id in self._own_ids:
                continue
            try:
                name, values = codec.decode(msg.arbitration_id, bytes(msg.data))
                self._on_frame(msg.arbitration_id, name, values)
            except codec.FrameError as exc:
                self._reject(exc.reason, str(exc))

    def _reject(self, reason: str, text: str) -> None:
        self.rejects[reason] += 1
        if self.rejects[reason] in (1, 10, 100) or self.rejects[reason] % 1000 == 0:
            log.warning("U-HEx: dropped a frame (%s, %d so far): %s", reason, self.rejects[reason], text)

    def _on_frame(self, fid: int, name: str, v: dict) -> None:
        now_s = self.clock.now_s()
        if name == codec.HEARTBEAT:
            if self._hb_counter is not None and v["Counter"] != (self._hb_counter + 1) % 256:
                self.rejects["heartbeat_gap"] += 1
            self._hb_counter, self._heartbeat_s = v["Counter"], now_s
            self.heartbeats += 1
            self.command_timeouts = v["CommandTimeouts"]
            self.state_hz = float(v["StateRate"]) or None
            self.device_state = int(v["State"])
            if self.device_state == codec.FAULTED and self.fault is None:
                self._latch_fault(0, 0)
        elif name == codec.FAULT:  # names the fault a FAULT heartbeat may have latched first
            if v["FaultCode"] != 0 and (self.fault is None or self.fault[0] == 0):
                self._latch_fault(int(v["FaultCode"]), int(v["FaultActuators"]))
        elif fid in self._state_ids:
            self._on_state_frame(name, v, now_s)
        else:
            raise codec.FrameError("unexpected", f"{name} is a host frame; another host on the bus?")

    def _latch_fault(self, code: int, actuators: int) -> None:
        self.fault = (code, actuators)
        log.error("U-HEx fault: %s", self._fault_text())
        try:
            self._send_torque(np.zeros(uhex.N_ACTUATORS))
        except ConnectionLostError:
            pass

    def _fault_text(self) -> str:
        if self.fault is None:
            return "none"
        code, act = self.fault
        if code == 0:
            return "FAULT state (no fault frame yet)"
        names = [uhex.ACTUATOR_NAMES[i] for i in range(uhex.N_ACTUATORS) if act >> i & 1]
        return f"{codec.FAULT_NAMES.get(code, code)} on {', '.join(names) or 'the device'}"

    def _on_state_frame(self, name: str, v: dict, now_s: float) -> None:
        sample = int(v.pop("Sample"))
        if self._last_sample is not None and not sample_newer(sample, self._last_sample):
            raise codec.FrameError("stale", f"{name} of sample {sample} after sample {self._last_sample} (out of order)")
        frames = self._pending.setdefault(sample, {})
        frames[name] = v
        if len(frames) < len(codec.STATE_FRAMES):
            if len(self._pending) > 3:  # samples that never completed
                oldest = min(self._pending, key=lambda s: (s - sample) % 256)
                self._pending.pop(oldest)
                self.rejects["incomplete"] += 1
            return
        del self._pending[sample]
        for s in [s for s in self._pending if not sample_newer(s, sample)]:
            self._pending.pop(s)
            self.rejects["incomplete"] += 1
        q = np.array([frames[f][j] for f in codec.JOINT_FRAMES for j in uhex.JOINT_NAMES if j in frames[f]])
        bad = (q < uhex.HUMAN_LOWER_RAD - RANGE_MARGIN_RAD) | (q > uhex.HUMAN_UPPER_RAD + RANGE_MARGIN_RAD)
        if bad.any():
            raise codec.FrameError("range", f"sample {sample}: joints {np.flatnonzero(bad).tolist()} outside the "
                                            f"worn range ({q[bad].round(3).tolist()} rad)")
        motor = np.array([[frames[f]["Position"], frames[f]["Velocity"], frames[f]["Current"]] for f in codec.MOTOR_FRAMES])
        if self._q_prev is not None and self._last_sample is not None and self.state_hz:
            dt_s = ((sample - self._last_sample) % 256) / self.state_hz
            alpha = dt_s / (self.config.velocity_filter_s + dt_s)
            self._qd = self._qd + alpha * ((q - self._q_prev) / dt_s - self._qd)
        self._q_prev, self._last_sample = q, sample
        state = ExoState(stamp_s=now_s, joint_position_rad=q, joint_velocity_rad_s=self._qd.copy(),
                         motor_position_rad=motor[:, 0], motor_velocity_rad_s=motor[:, 1],
                         motor_torque_nm=self._kt * motor[:, 2])
        with self._lock:
            self._latest, self.latest_sample = state, sample
        self.samples += 1

    # ------------------------------------------------------------------ read / write
    def _check_health(self) -> None:
        cfg, now_s = self.config, self.clock.now_s()
        where = f"U-HEx on {cfg.interface} {cfg.channel}"
        if self.lost_reason is not None:
            raise ConnectionLostError(f"{where}: {self.lost_reason}")
        if self._heartbeat_s is None or now_s - self._heartbeat_s > cfg.heartbeat_timeout_s:
            raise ConnectionLostError(f"{where}: no heartbeat for {cfg.heartbeat_timeout_s * 1e3:.0f} ms; "
                                      "the device zeroes its torque when commands stop")
        if self.fault is not None:
            raise DeviceFaultError(f"{where}: device fault {self._fault_text()}; torque is zero; "
                                   "home() clears it once the cause is gone")
        if self._latest is None or now_s - self._latest.stamp_s > cfg.state_timeout_s:
            raise ConnectionLostError(f"{where}: no complete state sample for {cfg.state_timeout_s * 1e3:.0f} ms "
                                      f"(dropped frames: {dict(self.rejects)})")

    def _do_read(self) -> ExoState:
        self._check_health()
        with self._lock:
            return self._latest

    def _do_write(self, command: ExoCommand) -> Applied:
        applied = check_exo_torques(command.motor_torque_nm, self._limit)
        try:
            self._check_health()
        except DeviceFaultError:
            self._send_torque(np.zeros(uhex.N_ACTUATORS))
            raise
        self._send_torque(applied.values)
        return Applied(values=np.round(applied.values, 3), clipped=applied.clipped, stamp_s=self.clock.now_s())

    def counters(self) -> dict:
        return {"samples": self.samples, "rejects": dict(self.rejects), "command_timeouts": self.command_timeouts,
                "device_state": codec.STATE_NAMES.get(self.device_state, self.device_state),
                "fault": self._fault_text()}
