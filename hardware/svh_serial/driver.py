"""``SvhSerialHand``: the real Schunk SVH over its serial port (driver name ``svh-serial``).

connect(): open the port (921600 8N1), then up to ``connect_attempts`` times: restart the
index, disable all channels and send, per channel, a feedback request, the homing position
settings and the current settings (28 frames); the attempt succeeds when every frame was
answered, a silent hand fails at once. Then read the firmware version and send the
controller parameter set chosen for it (``parameters_for_firmware``).

home(): every channel in ``RESET_ORDER`` against its hard stop (``SvhHoming``), then every
channel enabled and holding its idle position, and the stream thread starts.

Stream thread: one ``SET_CONTROL_COMMAND_ALL`` with the newest targets per period
(``stream_hz``; at most ``stream_window`` awaiting their replies); its reply is the
feedback of all channels, so ``read()`` and ``write()`` never touch the port: the 1 kHz
node loop only copies arrays. ``read()`` raises
``ConnectionLostError`` when no valid feedback came for ``lost_after_s`` (the hand holds
its last target on its own meanwhile) or the port is gone.

write(): targets validated, clipped to ``[0, range]`` per channel (reported in
``Applied``), converted to ticks, and checked inside the homed tick range: an
out-of-range value is never sent.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace

import numpy as np

from hardware import svh
from hardware.clock import Clock, WallClock
from hardware.driver import HandDriver
from hardware.errors import ConnectionLostError, HardwareError, InvalidCommandError
from hardware.svh_serial import protocol as p
from hardware.svh_serial.config import SvhSerialConfig
from hardware.svh_serial.framing import Frame
from hardware.svh_serial.homing import DEFAULT_HOME, HomeSettings, TickMap
from hardware.svh_serial.homing_run import SvhHoming
from hardware.svh_serial.link import ReplyTimeoutError, SerialLink
from hardware.svh_serial.protocol import Cmd
from hardware.types import (
    Applied,
    HandCommand,
    HandState,
    checked_vector,
    clip_to_range,
)

log = logging.getLogger(__name__)


class SvhSerialHand(HandDriver):
    """See the module docstring. ``SvhSerialHand(config, clock=None, home=DEFAULT_HOME)``;
    ``home``: the channels' ``HomeSettings`` (directions, offsets, ranges, factors)."""

    name = "svh-serial"

    def __init__(self, config: SvhSerialConfig | None = None, clock: Clock | None = None,
                 home: tuple[HomeSettings, ...] = DEFAULT_HOME) -> None:
        super().__init__()
        self.config = cfg = config or SvhSerialConfig()
        if len(home) != p.N_CHANNELS:
            raise HardwareError(f"home: expected {p.N_CHANNELS} HomeSettings, got {len(home)}")
        self.home_settings = tuple(home)
        self.clock = clock or WallClock()
        self.link = SerialLink(cfg.port, cfg.baudrate, cfg.reply_timeout_s, match_index=cfg.match_index,
                               on_reply=self._on_reply)
        self.params = p.default_parameters()
        self.position_settings = list(self.params.position)  # what the hand last replied
        self.current_settings = list(self.params.current)
        self.controller_state: p.ControllerState | None = None
        self.firmware: p.FirmwareInfo | None = None
        self.tick_map: TickMap | None = None
        self.enable_mask = 0
        self.connect_attempts_used = 0
        self.n_clipped_commands = 0
        self._kt = np.asarray(cfg.torque_constant_nm_per_a, float)
        self._lock = threading.Lock()
        self._pos_ticks = np.zeros(p.N_CHANNELS, np.int64)
        self._cur_ma = np.zeros(p.N_CHANNELS)
        self._fb_stamp_s: float | None = None
        self._q_rad = np.zeros(p.N_CHANNELS)
        self._v_rad_s = np.zeros(p.N_CHANNELS)
        self._target_ticks: np.ndarray | None = None
        self._stream_stop = threading.Event()
        self._stream: threading.Thread | None = None

    # ------------------------------------------------------------------ replies (reader thread)
    def _on_reply(self, frame: Frame) -> None:
        """Decode a reply into the driver's state; ``ProtocolError`` drops it (counted)."""
        cmd, ch, data = frame.command, frame.channel, frame.payload
        if cmd in (Cmd.GET_CONTROL_FEEDBACK, Cmd.SET_CONTROL_COMMAND):
            self._check_channel(ch)
            pos, cur = p.unpack_feedback(data)
            ticks, ma = self._pos_ticks.copy(), self._cur_ma.copy()
            ticks[ch], ma[ch] = pos, cur
            self._store_feedback(ticks, ma)
        elif cmd in (Cmd.GET_CONTROL_FEEDBACK_ALL, Cmd.SET_CONTROL_COMMAND_ALL):
            self._store_feedback(*p.unpack_feedback_all(data))
        elif cmd in (Cmd.GET_POSITION_SETTINGS, Cmd.SET_POSITION_SETTINGS):
            self._check_channel(ch)
            s = p.PositionSettings.unpack(data)
            if not s.wmn < s.wmx or not s.dwmx > 0:
                raise p.ProtocolError(f"position settings of channel {ch} are unusable ({s})")
            self.position_settings[ch] = s
        elif cmd in (Cmd.GET_CURRENT_SETTINGS, Cmd.SET_CURRENT_SETTINGS):
            self._check_channel(ch)
            s = p.CurrentSettings.unpack(data)
            if not s.wmn < 0 < s.wmx:
                raise p.ProtocolError(f"current settings of channel {ch} are unusable ({s})")
            self.current_settings[ch] = s
        elif cmd in (Cmd.GET_CONTROLLER_STATE, Cmd.SET_CONTROLLER_STATE):
            self.controller_state = p.ControllerState.unpack(data)
        elif cmd == Cmd.GET_FIRMWARE_INFO:
            self.firmware = p.FirmwareInfo.unpack(data)
        elif cmd > Cmd.GET_FIRMWARE_INFO:
            raise p.ProtocolError(f"unknown command 0x{cmd:X}")

    @staticmethod
    def _check_channel(ch: int) -> None:
        if ch >= p.N_CHANNELS:
            raise p.ProtocolError(f"channel {ch} in a reply; the SVH has channels 0..8")

    def _store_feedback(self, ticks: np.ndarray, cur_ma: np.ndarray) -> None:
        now_s = self.clock.now_s()
        with self._lock:
            if self.tick_map is not None:
                q = self.tick_map.to_rad(ticks)
                if self._fb_stamp_s is not None and now_s > self._fb_stamp_s:
                    dt_s = now_s - self._fb_stamp_s
                    alpha = dt_s / (self.config.velocity_filter_s + dt_s)
                    self._v_rad_s += alpha * ((q - self._q_rad) / dt_s - self._v_rad_s)
                self._q_rad = q
            self._pos_ticks, self._cur_ma, self._fb_stamp_s = ticks, np.asarray(cur_ma, float), now_s

    def feedback_ticks(self) -> tuple[np.ndarray, np.ndarray, float | None]:
        """(positions (9,) [ticks], currents (9,) [mA], stamp) of the newest feedback."""
        with self._lock:
            return self._pos_ticks.copy(), self._cur_ma.copy(), self._fb_stamp_s

    # ------------------------------------------------------------------ commands
    def send(self, command: int, channel: int = 0, payload: bytes = b"", retries: int | None = None) -> Frame:
        """One command and its reply (the link serialises every caller); a lost reply is
        retried up to ``command_retries`` times (every command is idempotent)."""
        retries = self.config.command_retries if retries is None else retries
        for attempt in range(retries + 1):
            try:
                return self.link.transact(command, channel, payload)
            except ReplyTimeoutError:
                if attempt == retries:
                    raise
                log.warning("SVH on %s: reply to 0x%02X lost, retrying", self.config.port, command)

    def set_controller_state(self, state: p.ControllerState) -> None:
        self.send(Cmd.SET_CONTROLLER_STATE, 0, state.pack())

    def disable_all(self) -> None:
        self.set_controller_state(p.ControllerState(0x1F, 0x1F, 0, 0, 0, 0))
        self.enable_mask = 0

    def enable(self, ch: int) -> None:
        """§3's enable sequence; unlike the vendor's, step 4 keeps the controllers on when
        another channel already runs (its 0,0 briefly switches them off)."""
        first = self.enable_mask == 0
        mask = self.enable_mask | 1 << ch | p.DCDC_BIT
        if first:
            for reset, on in ((0, 0), (p.DCDC_BIT, 0), (p.DCDC_BIT, 1)):
                self.set_controller_state(p.ControllerState(0x1F, 0x1F, reset, reset, on, on))
                time.sleep(2e-3)
        self.set_controller_state(p.ControllerState(0x1F, 0x1F, mask, mask, 1, 1))
        time.sleep(5e-4)
        self.set_controller_state(p.ControllerState(0x1F, 0x1F, mask, mask, 1, 1))
        self.enable_mask |= 1 << ch

    def set_target(self, ch: int, ticks: int) -> tuple[int, int]:
        """``SET_CONTROL_COMMAND`` of one channel; returns its (position, current) reply."""
        reply = self.send(Cmd.SET_CONTROL_COMMAND, ch, p.pack_target(ticks))
        return p.unpack_feedback(reply.payload)

    def send_settings(self, ch: int, position: p.PositionSettings | None = None,
                      current: p.CurrentSettings | None = None) -> None:
        if position is not None:
            self.send(Cmd.SET_POSITION_SETTINGS, ch, position.pack())
        if current is not None:
            self.send(Cmd.SET_CURRENT_SETTINGS, ch, current.pack())

    def set_current_limits_a(self, limit_a) -> None:
        """Force limits: the current controllers' ±limits [A] (9,), sent to the hand."""
        lim = checked_vector(limit_a, p.N_CHANNELS, "SVH current limits [A]")
        for ch in range(p.N_CHANNELS):
            ma = 1e3 * abs(lim[ch])
            if ma > p.CURRENT_WARNING_MA[ch]:
                log.warning("SVH channel %d: current limit %.0f mA is above the warning limit %d mA",
                            ch, ma, p.CURRENT_WARNING_MA[ch])
            self.send_settings(ch, current=replace(self.current_settings[ch], wmn=-ma, wmx=ma))

    # ------------------------------------------------------------------ lifecycle
    def _do_connect(self) -> None:
        self.link.open()
        try:
            self._connect_sequence()
            self.firmware = None
            self.send(Cmd.GET_FIRMWARE_INFO)
            fw = self.firmware
            self.params = p.parameters_for_firmware(fw.major, fw.minor)
            log.info("SVH on %s: firmware %s %d.%d (%s): parameter set %s", self.config.port, fw.ident,
                     fw.major, fw.minor, fw.text, self.params.name)
            for ch in range(p.N_CHANNELS):
                self.send_settings(ch, self.params.position[ch], self.params.current[ch])
            if self.config.current_limit_a:
                self.set_current_limits_a(self.config.current_limit_a)
        except BaseException:
            self.link.close()
            raise

    def _connect_sequence(self) -> None:
        cfg = self.config
        for attempt in range(1, cfg.connect_attempts + 1):
            self.connect_attempts_used = attempt
            self.link.reset_counts()
            answered, frames = 0, 0
            frames_of = [(Cmd.SET_CONTROLLER_STATE, 0, p.ControllerState(0x1F, 0x1F, 0, 0, 0, 0).pack())]
            for ch in range(p.N_CHANNELS):
                frames_of += [(Cmd.GET_CONTROL_FEEDBACK, ch, b""),
                              (Cmd.SET_POSITION_SETTINGS, ch, self.params.reset_position(ch).pack()),
                              (Cmd.SET_CURRENT_SETTINGS, ch, self.params.current[ch].pack())]
            for command, ch, payload in frames_of:
                frames += 1
                try:
                    self.send(command, ch, payload, retries=0)
                    answered += 1
                except ReplyTimeoutError:
                    pass
            self.enable_mask = 0
            if answered == frames:
                log.info("SVH on %s: connected (attempt %d, %d frames answered)", cfg.port, attempt, answered)
                return
            log.warning("SVH on %s: connect attempt %d: %d of %d frames answered", cfg.port, attempt, answered, frames)
            if answered == 0:
                raise ConnectionLostError(
                    f"SVH on {cfg.port}: no answer to any of {frames} frames; is the hand powered and the "
                    "adapter on this port (921600 8N1)?"
                )
        raise ConnectionLostError(
            f"SVH on {cfg.port}: connect failed after {cfg.connect_attempts} attempts (frames lost: "
            f"{self.link.timeouts} timeouts, {self.link.rejected} rejected replies)"
        )

    def _do_home(self) -> None:
        self.stop_stream()
        homing = SvhHoming(self)
        self.tick_map = homing.run()
        for ch in range(p.N_CHANNELS):
            self.enable(ch)
        with self._lock:
            self._target_ticks = self.tick_map.idle_ticks.copy()
            self._fb_stamp_s = None
            self._v_rad_s[:] = 0.0
        self.send(Cmd.SET_CONTROL_COMMAND_ALL, 0, p.pack_targets_all(self.tick_map.idle_ticks))
        self.start_stream()

    def _do_disconnect(self) -> None:
        self.stop_stream()
        try:
            if self.link.lost_reason is None:
                self.disable_all()
        except ConnectionLostError as exc:
            log.warning("SVH on %s: could not disable the channels: %s", self.config.port, exc)
        finally:
            self.link.close()

    # ------------------------------------------------------------------ stream
    def start_stream(self) -> None:
        """Start the command/feedback stream (``home`` does); a no-op when it runs."""
        if self._stream is not None:
            return
        self._stream_stop.clear()
        self._stream = threading.Thread(target=self._stream_loop, name="svh-stream", daemon=True)
        self._stream.start()

    def stop_stream(self) -> None:
        """Stop the stream (the hand holds its last target; ``read`` goes stale)."""
        self._stream_stop.set()
        if self._stream is not None:
            self._stream.join(timeout=2.0)
            self._stream = None

    def _stream_loop(self) -> None:
        period_s = 1.0 / self.config.stream_hz if self.config.stream_hz > 0 else 0.0
        next_s = time.perf_counter()
        while not self._stream_stop.is_set():
            with self._lock:
                targets = self._target_ticks.copy()
            try:
                self.link.send_windowed(Cmd.SET_CONTROL_COMMAND_ALL, 0, p.pack_targets_all(targets),
                                        window=self.config.stream_window)
            except ConnectionLostError:
                return  # the port is gone: read() reports it
            if period_s:
                next_s = max(next_s + period_s, time.perf_counter() - period_s)
                self._stream_stop.wait(max(next_s - time.perf_counter(), 0.0))

    # ------------------------------------------------------------------ read / write
    def _check_fresh(self) -> float:
        if self.link.lost_reason is not None:
            raise ConnectionLostError(f"SVH on {self.config.port}: {self.link.lost_reason}; the hand holds its "
                                      "last target; reconnect and home")
        stamp = self._fb_stamp_s
        now_s = self.clock.now_s()
        if stamp is None or now_s - stamp > self.config.lost_after_s:
            raise ConnectionLostError(
                f"SVH on {self.config.port}: no valid feedback for {self.config.lost_after_s * 1e3:.0f} ms "
                f"({self.link.timeouts} timeouts, {self.link.rejected} rejected replies); the hand holds its last target"
            )
        return stamp

    def _do_read(self) -> HandState:
        self._check_fresh()
        with self._lock:
            q, v, ma, stamp = self._q_rad.copy(), self._v_rad_s.copy(), self._cur_ma.copy(), self._fb_stamp_s
        current_a = 1e-3 * ma
        a = svh.coupling_matrix()
        return HandState(stamp_s=stamp, channel_position_rad=q, channel_velocity_rad_s=v,
                         channel_current_a=current_a, channel_torque_nm=self._kt * current_a,
                         joint_position_rad=a @ q, joint_velocity_rad_s=a @ v)

    def channel_upper_rad(self) -> np.ndarray:
        """Upper limit of each channel's target [rad]: the joint's range and the homed range."""
        return np.minimum(svh.CHANNEL_UPPER_RAD, self.tick_map.upper_rad)

    def _do_write(self, command: HandCommand) -> Applied:
        self._check_fresh()
        v = checked_vector(command.channel_target_rad, p.N_CHANNELS, "SVH channel targets [rad]")
        applied = clip_to_range(v, svh.CHANNEL_LOWER_RAD, self.channel_upper_rad())
        ticks = self.tick_map.to_ticks(applied.values)
        if not self.tick_map.in_range(ticks).all():  # cannot happen after clipping; never send it
            raise InvalidCommandError(f"SVH targets {ticks.tolist()} [ticks] leave the homed range; not sent")
        if applied.any_clipped:
            self.n_clipped_commands += 1
            log.debug("SVH targets clipped on channels %s", np.flatnonzero(applied.clipped).tolist())
        with self._lock:
            self._target_ticks = ticks
        return Applied(values=applied.values, clipped=applied.clipped, stamp_s=self.clock.now_s())

    def counters(self) -> dict:
        lk = self.link
        return {"sent": lk.sent, "received": lk.received, "timeouts": lk.timeouts, "truncated": lk.truncated,
                "bad_checksum": lk.parser.bad_checksum, "bad_length": lk.parser.bad_length,
                "skipped_bytes": lk.parser.skipped_bytes, "unexpected": dict(lk.unexpected),
                "clipped_commands": self.n_clipped_commands}
