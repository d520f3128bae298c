"""The U-HEx's side of the CAN protocol, driven by any simulated exoskeleton.

``UHexEmulator(plant, interface, channel, ...)``: ``plant`` is an ``ExoDriver`` that is
also a ``SimulatedDevice`` (e.g. ``sim_backend.SimExo`` worn by a virtual operator). A
thread runs the device at ``physics_dt_s`` on the wall clock (at most ``MAX_STEPS``
steps at once when it falls behind):

- reads ``UHEX_ENABLE`` (enable, clear fault) and ``UHEX_TORQUE_CMD`` (CRC checked, bad
  frames counted in ``rejects``); torques apply only while ENABLED and for at most
  ``command_timeout_s`` after the last command (then zero, counted in the heartbeat);
- steps the plant and, every ``1/state_hz`` of its time, sends the 10 state frames of one
  sample; every ``1/heartbeat_hz`` the heartbeat (and the fault frame while faulted).
  Motor current = torque / ``torque_constant_nm_per_a``.

Faults (``inject(kind, count=1)``, on the next ``count`` samples): ``bad_crc``,
``corrupt`` (a data byte flipped, CRC left), ``truncated`` (5 data bytes),
``unknown_id`` (an extra frame 0x1FF), ``out_of_order`` (a sample's frames held and sent
after the next sample's). ``raise_fault(code, actuators)`` latches a device fault (zero
torque until cleared), ``stop_answering()``/``resume()``, ``disappear()`` (bus closed).
"""

from __future__ import annotations

import logging
import time
from collections import Counter

import can
import numpy as np

from hardware import uhex
from hardware.driver import DriverState
from hardware.emulation import EmulatorThread
from hardware.types import ExoCommand
from hardware.uhex_can import codec
from hardware.uhex_can.driver import open_bus

log = logging.getLogger(__name__)

#: Most physics steps per turn of the loop (10 ms); beyond, simulated time falls behind.
MAX_STEPS = 10
FAULTS = ("bad_crc", "corrupt", "truncated", "unknown_id", "out_of_order")


class UHexEmulator(EmulatorThread):
    FAULTS = FAULTS
    DEVICE = "U-HEx"

    def __init__(self, plant, interface: str = "udp_multicast", channel: str = "239.74.163.2",
                 bitrate: int = 1_000_000, udp_port: int = 0, state_hz: float = 500.0,
                 heartbeat_hz: float = 50.0, physics_dt_s: float = 1e-3, command_timeout_s: float = 0.05,
                 torque_constant_nm_per_a=(0.1,) * uhex.N_ACTUATORS) -> None:
        super().__init__()
        self.plant = plant
        if plant.state is DriverState.DISCONNECTED:
            plant.connect()
        if plant.state is DriverState.CONNECTED:
            plant.home()
        self.bus = open_bus(interface, channel, bitrate, udp_port)
        self.physics_dt_s, self.command_timeout_s = physics_dt_s, command_timeout_s
        self.steps_per_sample = max(1, round(1.0 / (state_hz * physics_dt_s)))
        self.state_period_s = self.steps_per_sample * physics_dt_s
        self.heartbeat_period_s = 1.0 / heartbeat_hz
        self._kt = np.asarray(torque_constant_nm_per_a, float)
        self.state = codec.DISABLED
        self.fault = (0, 0)
        self.fault_count = 0
        self.torque_nm = np.zeros(uhex.N_ACTUATORS)
        self.command_timeouts = 0
        self.rejects: Counter = Counter()
        self.commands = 0
        self.sample = 0
        self._held: list[can.Message] = []
        self._hb = 0
        self._last_cmd_s: float | None = None
        self._own = {codec.frame_id(n) for n in (*codec.STATE_FRAMES, codec.HEARTBEAT, codec.FAULT)}

    # ------------------------------------------------------------------ control
    def raise_fault(self, code: int = 1, actuators: int = 0b00001) -> None:
        with self._lock:
            self.state, self.fault = codec.FAULTED, (code, actuators)
            self.fault_count += 1
            self.torque_nm[:] = 0.0

    def disappear(self) -> None:
        """Leave the bus as an unplugged device would: no heartbeat, no state."""
        self._join()
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def close(self) -> None:
        self.disappear()
        self.plant.disconnect()

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        """Physics steps on the wall clock (at most ``MAX_STEPS`` per turn: on a slow machine
        the device's time stretches); a state sample every ``state_period_s`` of device
        time (the ``Sample`` counter counts those periods, skipped ones included, so the
        host's velocities are true in device time); the heartbeat on the wall clock."""
        now = time.perf_counter()
        t_sim, t_hb, steps = now, now, 0
        while not self._stop.is_set():
            self._receive()
            self._apply_torque(time.perf_counter())
            now = time.perf_counter()
            n = min(int((now - t_sim) / self.physics_dt_s), MAX_STEPS)
            if n > 0:
                self.plant.advance(n * self.physics_dt_s)
                periods = (steps + n) // self.steps_per_sample - steps // self.steps_per_sample
                steps += n
                if periods and not self._silent:
                    self._send_state(periods)
            t_sim = max(t_sim + n * self.physics_dt_s, now - MAX_STEPS * self.physics_dt_s)
            if now >= t_hb:
                if not self._silent:
                    self._send_heartbeat()
                t_hb = max(t_hb + self.heartbeat_period_s, now)
            wait = min(t_sim + self.physics_dt_s, t_hb) - time.perf_counter()
            if wait > 0:
                time.sleep(wait)

    def _receive(self) -> None:
        while True:
            try:
                msg = self.bus.recv(timeout=0.0)
            except (can.CanError, OSError, ValueError):
                return
            if msg is None:
                return
            if msg.arbitration_id in self._own:
                continue
            try:
                name, v = codec.decode(msg.arbitration_id, bytes(msg.data))
            except codec.FrameError as exc:
                self.rejects[exc.reason] += 1
                continue
            with self._lock:
                if name == codec.ENABLE:
                    if v["ClearFault"] and self.state == codec.FAULTED:
                        self.state, self.fault = codec.DISABLED, (0, 0)
                    if self.state != codec.FAULTED:
                        self.state = codec.ENABLED if v["Enable"] else codec.DISABLED
                elif name == codec.TORQUE_CMD:
                    self.commands += 1
                    self._last_cmd_s = time.perf_counter()
                    self.torque_nm = np.array([v[s] for s in codec.TORQUE_SIGNALS])
                else:
                    self.rejects["unexpected"] += 1

    def _apply_torque(self, now_s: float) -> None:
        with self._lock:
            fresh = self._last_cmd_s is not None and now_s - self._last_cmd_s <= self.command_timeout_s
            if self.state == codec.ENABLED and self._last_cmd_s is not None and not fresh:
                self.command_timeouts += 1
                self._last_cmd_s = None
            tau = self.torque_nm if (self.state == codec.ENABLED and fresh) else np.zeros(uhex.N_ACTUATORS)
        self.applied_nm = tau
        self.plant.write(ExoCommand(motor_torque_nm=tau))

    def _frame(self, name: str, values: dict) -> can.Message:
        fid, data = codec.encode(name, values)
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def _send_state(self, periods: int = 1) -> None:
        s = self.plant.read()
        self.sample = (self.sample + periods) % 256
        q = np.clip(s.joint_position_rad, -3.2768, 3.2767)
        joints = dict(zip(uhex.JOINT_NAMES, q.tolist()))
        msgs = []
        for k, name in enumerate(codec.JOINT_FRAMES):
            values = {j: round(joints[j], 4) for j in uhex.JOINT_NAMES[3 * k: 3 * k + 3]}
            msgs.append(self._frame(name, {**values, "Sample": self.sample}))
        current = np.clip(self.applied_nm / self._kt, -32.768, 32.767)
        for i, name in enumerate(codec.MOTOR_FRAMES):
            msgs.append(self._frame(name, {"Position": round(float(np.clip(s.motor_position_rad[i], -3.2768, 3.2767)), 4),
                                           "Velocity": round(float(np.clip(s.motor_velocity_rad_s[i], -32.768, 32.767)), 3),
                                           "Current": round(float(current[i]), 3), "Sample": self.sample}))
        kind = self._take_fault()
        if kind == "bad_crc":
            msgs[3].data[7] ^= 0xFF
        elif kind == "corrupt":
            msgs[3].data[1] ^= 0x40
        elif kind == "truncated":
            msgs[3].data, msgs[3].dlc = msgs[3].data[:5], 5
        elif kind == "unknown_id":
            msgs.insert(0, can.Message(arbitration_id=0x1FF, data=bytes(8), is_extended_id=False))
        elif kind == "out_of_order":
            self._held += msgs
            return
        if self._held:
            msgs, self._held = msgs + self._held, []
        for m in msgs:
            self._send(m)

    def _send_heartbeat(self) -> None:
        if self.state == codec.FAULTED:
            code, act = self.fault
            self._send(self._frame(codec.FAULT, {"FaultCode": code, "FaultActuators": act,
                                                 "FaultCount": self.fault_count % 65536}))
        self._hb = (self._hb + 1) % 256
        self._send(self._frame(codec.HEARTBEAT, {"State": self.state, "Counter": self._hb,
                                                 "CommandTimeouts": self.command_timeouts % 65536,
                                                 "StateRate": int(round(1.0 / self.state_period_s))}))

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.01)
        except (can.CanError, OSError) as exc:
            log.debug("U-HEx emulator: send failed: %s", exc)
