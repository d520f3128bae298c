"""The SVH's side of the serial protocol on a pseudo-terminal, with faults on demand.

``SvhEmulator(plant)`` opens a pty; ``path`` is the device a driver opens. Its thread
reads frames (the same ``FrameParser`` as the host), answers **every** valid one with the
same index and address and a 64-byte payload (§2: SET commands are answered like their
GET); a second thread steps the plant at 1 kHz on the wall clock. A reply leaves no earlier
than ``frame_time_s`` (0.78 ms, 72 bytes at 921600 baud) after its request arrived and
after the previous reply left.

Faults (``inject(kind, count=1)``, applied to the next ``count`` replies):
``bad_checksum`` (checksum bytes wrong), ``corrupt`` (a payload byte flipped, checksums
left), ``bad_length`` (a length field far too long), ``truncate`` (only the first half of
the frame), ``unknown_address`` (command 0xE), ``out_of_order`` (the reply is held back
and sent just after the next one that is not), ``silent`` (no reply), ``garbage`` (random bytes before
the reply). ``stop_answering()`` / ``resume()``; ``disappear()`` closes the pty (a
device unplugged).
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from collections import Counter
from dataclasses import replace

import numpy as np

from hardware.emulation import EmulatorThread
from hardware.svh_serial import protocol as p
from hardware.svh_serial.framing import FRAME_BYTES, Frame, FrameParser, encode_frame
from hardware.svh_serial.protocol import Cmd

log = logging.getLogger(__name__)

#: Physics step of the plant and the most it advances at once [s].
PHYSICS_DT_S = 1e-3
MAX_STEP_S = 1e-3
FAULTS = ("bad_checksum", "corrupt", "bad_length", "truncate", "unknown_address", "out_of_order",
          "silent", "garbage")


class SvhDevice:
    """The hand's protocol state and its answers (no I/O): ``handle(frame) -> payload | None``."""

    def __init__(self, plant, firmware: tuple[int, int] = (2, 3)) -> None:
        self.plant = plant
        params = p.default_parameters()
        self.position = list(params.position)
        self.current = list(params.current)
        self.state = p.ControllerState(0, 0, 0, 0, 0, 0)
        self.encoder = [1] * p.N_CHANNELS
        self.firmware = p.FirmwareInfo("SVH ", firmware[0], firmware[1], "exograsp SVH emulator")
        self.target_ticks = np.zeros(p.N_CHANNELS, np.int64)
        self.rejected = Counter()
        self.commands = Counter()

    def enabled(self) -> np.ndarray:
        s = self.state
        on = bool(s.pos_ctrl & 1) and bool(s.cur_ctrl & 1) and bool(s.pwm_reset & p.DCDC_BIT)
        return np.array([on and bool(s.pwm_reset >> c & 1) for c in range(p.N_CHANNELS)])

    def step(self, dt_s: float) -> None:
        self.plant.step(dt_s, self.target_ticks, self.enabled(), tuple(self.position), tuple(self.current))

    def _feedback(self, ch: int) -> bytes:
        return p.pack_feedback(int(self.plant.position_ticks[ch]), int(round(self.plant.current_ma[ch])))

    def _feedback_all(self) -> bytes:
        return p.pack_feedback_all(self.plant.position_ticks, np.round(self.plant.current_ma))

    def handle(self, frame: Frame) -> bytes | None:
        cmd, ch, data = frame.command, frame.channel, frame.payload
        if cmd > Cmd.GET_FIRMWARE_INFO or (cmd in p.CHANNEL_COMMANDS and ch >= p.N_CHANNELS):
            self.rejected["address"] += 1
            return None
        self.commands[Cmd(cmd).name] += 1
        try:
            if cmd == Cmd.SET_CONTROL_COMMAND:
                self.target_ticks[ch] = p.unpack_target(data)
            elif cmd == Cmd.SET_CONTROL_COMMAND_ALL:
                self.target_ticks[:] = p.unpack_targets_all(data)
            elif cmd == Cmd.SET_POSITION_SETTINGS:
                self.position[ch] = p.PositionSettings.unpack(data)
            elif cmd == Cmd.SET_CURRENT_SETTINGS:
                self.current[ch] = p.CurrentSettings.unpack(data)
            elif cmd == Cmd.SET_CONTROLLER_STATE:
                self._set_state(p.ControllerState.unpack(data))
            elif cmd == Cmd.SET_ENCODER_VALUES:
                self.encoder = list(np.frombuffer(data[:36], "<u4"))
        except p.ProtocolError:
            self.rejected["payload"] += 1
            return None
        if cmd in (Cmd.GET_CONTROL_FEEDBACK, Cmd.SET_CONTROL_COMMAND):
            return self._feedback(ch)
        if cmd in (Cmd.GET_CONTROL_FEEDBACK_ALL, Cmd.SET_CONTROL_COMMAND_ALL):
            return self._feedback_all()
        if cmd in (Cmd.GET_POSITION_SETTINGS, Cmd.SET_POSITION_SETTINGS):
            return self.position[min(ch, p.N_CHANNELS - 1)].pack()
        if cmd in (Cmd.GET_CURRENT_SETTINGS, Cmd.SET_CURRENT_SETTINGS):
            return self.current[min(ch, p.N_CHANNELS - 1)].pack()
        if cmd in (Cmd.GET_CONTROLLER_STATE, Cmd.SET_CONTROLLER_STATE):
            return self.state.pack()
        if cmd in (Cmd.GET_ENCODER_VALUES, Cmd.SET_ENCODER_VALUES):
            return np.asarray(self.encoder, "<u4").tobytes()
        return self.firmware.pack()

    def _set_state(self, s: p.ControllerState) -> None:
        # Writing 0x1F to the fault/otw words clears them (a fault stays until cleared).
        self.state = replace(s, pwm_fault=0 if s.pwm_fault == 0x1F else self.state.pwm_fault,
                             pwm_otw=0 if s.pwm_otw == 0x1F else self.state.pwm_otw)


class SvhEmulator(EmulatorThread):
    """``SvhEmulator(plant, link=None, frame_time_s=0.78e-3)``; ``start()``, ``close()``;
    a context manager. ``link``: a path symlinked to the pty (e.g. ``/tmp/svh``)."""

    FAULTS = FAULTS
    DEVICE = "SVH"

    def __init__(self, plant, link: str | None = None, frame_time_s: float = 0.78e-3,
                 firmware: tuple[int, int] = (2, 3), seed: int = 0) -> None:
        super().__init__()
        self.device = SvhDevice(plant, firmware)
        self.frame_time_s = frame_time_s
        self.parser = FrameParser()
        self.replies = 0
        self._held = b""
        self._tx_free_s = 0.0
        self._rng = np.random.default_rng(seed)
        self._master, slave = os.openpty()
        tty.setraw(slave)
        self._slave = slave
        self.path = os.ttyname(slave)
        self.link = link
        if link:
            if os.path.lexists(link):
                os.unlink(link)
            os.symlink(self.path, link)
        self._closed = False
        self._physics = threading.Thread(target=self._physics_loop, name="SVH emulator physics", daemon=True)

    # ------------------------------------------------------------------ control
    def disappear(self) -> None:
        """Close the pty as an unplugged adapter would: the host's reads fail."""
        self._join()
        if self._physics.is_alive():
            self._physics.join(timeout=2.0)
        self._close_fds()

    def close(self) -> None:
        self.disappear()
        if self.link and os.path.islink(self.link):
            os.unlink(self.link)

    def _close_fds(self) -> None:
        if not self._closed:
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    # ------------------------------------------------------------------ loop
    def start(self) -> SvhEmulator:
        if not self._physics.is_alive() and not self._stop.is_set():
            self._physics.start()
        return super().start()

    def _physics_loop(self) -> None:
        """The plant at ``PHYSICS_DT_S`` on the wall clock, in its own thread so that the
        replies never wait for it; at most ``MAX_STEP_S`` at once and a pause after each
        step, so a plant slower than real time stretches its time instead of starving
        the replies."""
        last_s = time.perf_counter()
        while not self._stop.wait(PHYSICS_DT_S):
            now_s = time.perf_counter()
            self.device.step(min(now_s - last_s, MAX_STEP_S))
            last_s = now_s

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 5e-3)
            now_s = time.perf_counter()
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:  # the host closed the port: wait for the next open
                time.sleep(1e-3)
                continue
            for frame in self.parser.feed(data):
                self._answer(frame, now_s)

    def _answer(self, frame: Frame, rx_s: float) -> None:
        payload = self.device.handle(frame)
        if payload is None or self._silent:
            return
        address = frame.address
        kind = self._take_fault()
        if kind == "silent":
            return
        if kind == "unknown_address":
            address = address & 0xF0 | 0x0E
        out = bytearray(encode_frame(frame.index, address, payload))
        if kind == "bad_checksum":
            out[-1] ^= 0xFF
        elif kind == "corrupt":
            out[10] ^= 0x5A
        elif kind == "bad_length":
            out[4:6] = (0xFFFF).to_bytes(2, "little")
        elif kind == "truncate":
            out = out[: FRAME_BYTES // 2]
        elif kind == "garbage":
            out = bytearray(self._rng.integers(0, 256, 17, dtype=np.uint8).tobytes().replace(b"\x4c", b"\x00")) + out
        # One frame at a time on the wire: a reply leaves a frame time after its request
        # arrived and after the previous reply left.
        self._tx_free_s = max(rx_s, self._tx_free_s) + self.frame_time_s
        wait_s = self._tx_free_s - time.perf_counter()
        if wait_s > 0:
            time.sleep(wait_s)
        if kind == "out_of_order":
            self._held += bytes(out)
            return
        if self._held:  # the held replies come after this one: out of order
            out, self._held = out + bytearray(self._held), b""
        try:
            os.write(self._master, bytes(out))
            self.replies += 1
        except OSError as exc:
            log.debug("SVH emulator: write failed: %s", exc)
