"""The serial link to an SVH: one reader thread, one writer at a time, one reply per frame.

Every frame sent is kept as *outstanding* (its index and address) until its reply comes.
The TX lock makes one writer at a time and keeps every TX at least ``tx_gap_s`` (782 µs,
the vendor's guard) after the previous one, so frames never interleave. Two ways to send:

- ``transact``: send and wait (``reply_timeout_s``) for this frame's reply (setup, homing);
- ``send_windowed``: send without waiting, with at most ``window`` frames outstanding (the
  stream: the hand answers frame after frame as the vendor's driver uses it, so a slow
  reply does not stall the next command).

The reader thread parses every byte (``FrameParser``): a frame with a bad checksum or
length is counted and dropped. A valid frame is matched to the outstanding ones: the
oldest match is the reply (older outstanding frames are then lost: counted in
``timeouts``); a frame matching none (late, out of order, an unknown address) is counted
in ``unexpected`` and dropped. A reply goes to ``on_reply`` (in the reader thread) before
it counts as received. A frame left unfinished for ``TRUNCATED_GAP_S`` is truncated: counted
and discarded. A closed or vanished port ends the reader; every later call raises
``ConnectionLostError``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import serial

from hardware.errors import ConnectionLostError, HardwareError
from hardware.svh_serial.framing import (
    Frame,
    FrameParser,
    IndexCounter,
    encode_frame,
    make_address,
)

log = logging.getLogger(__name__)

BAUDRATE = 921600
#: The vendor's pause after every TX ("the hardware will die" without it).
TX_GAP_S = 782e-6
#: Silence inside a frame that makes it truncated (bytes of a frame follow each other
#: within 11 µs at 921600 baud).
TRUNCATED_GAP_S = 5e-3


class ReplyTimeoutError(ConnectionLostError):
    """No valid reply to one frame within the reply timeout."""


@dataclass
class _Outstanding:
    index: int
    address: int
    sent_s: float
    reply: Frame | None = None
    lost: bool = False


class SerialLink:
    """``SerialLink(port, reply_timeout_s=0.05, ...)``; ``open()`` / ``close()``."""

    def __init__(self, port: str, baudrate: int = BAUDRATE, reply_timeout_s: float = 0.05,
                 tx_gap_s: float = TX_GAP_S, match_index: bool = True, on_reply=None) -> None:
        self.port, self.baudrate = port, baudrate
        self.reply_timeout_s, self.tx_gap_s, self.match_index = reply_timeout_s, tx_gap_s, match_index
        self.on_reply = on_reply
        self.parser = FrameParser()
        self.index = IndexCounter()
        self.sent = 0
        self.received = 0
        self.timeouts = 0
        self.truncated = 0
        #: Dropped valid frames by reason: late, address, index (out of order), payload.
        self.unexpected: Counter = Counter()
        self.lost_reason: str | None = None
        self._serial: serial.Serial | None = None
        self._tx_lock = threading.Lock()
        self._cv = threading.Condition()
        self._outstanding: deque[_Outstanding] = deque()
        self._last_tx_s = 0.0
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        try:
            self._serial = serial.Serial(self.port, self.baudrate, bytesize=8, parity="N", stopbits=1,
                                         timeout=TRUNCATED_GAP_S, rtscts=False, xonxoff=False)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HardwareError(
                f"cannot open the SVH serial port {self.port!r}: {exc}; check the path, that the adapter is "
                "plugged in and that you are in the 'dialout' group (docs/devices.md)"
            ) from None
        self.lost_reason = None
        self._stop.clear()
        self._reader = threading.Thread(target=self._read_loop, name=f"svh-rx {self.port}", daemon=True)
        self._reader.start()

    def close(self) -> None:
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
            self._reader = None
        if self._serial is not None:
            try:
                self._serial.close()
            finally:
                self._serial = None
        with self._cv:
            self._outstanding.clear()

    def reset_counts(self) -> None:
        """Restart the index at 0 and the sent/received counts (every connect attempt)."""
        with self._tx_lock, self._cv:
            self.index.reset()
            self.sent = self.received = 0
            self._outstanding.clear()

    @property
    def rejected(self) -> int:
        """Frames received and dropped: bad checksum or length, or no reply to anything sent."""
        return self.parser.rejected + sum(self.unexpected.values())

    # ------------------------------------------------------------------ TX
    def transact(self, command: int, channel: int = 0, payload: bytes = b"",
                 timeout_s: float | None = None) -> Frame:
        """Send one frame and return its reply; ``ReplyTimeoutError`` when none comes,
        ``ConnectionLostError`` when the port is gone."""
        out = self._send(command, channel, payload)
        deadline = out.sent_s + (self.reply_timeout_s if timeout_s is None else timeout_s)
        with self._cv:
            while out.reply is None and not out.lost and self.lost_reason is None:
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                self._cv.wait(left)
            if out.reply is None and not out.lost and out in self._outstanding:
                self._outstanding.remove(out)
                self.timeouts += 1
        if out.reply is None:
            self._check_alive()
            raise ReplyTimeoutError(
                f"SVH on {self.port}: no reply to command 0x{command:02X} channel {channel} (index {out.index}) "
                f"within {1e3 * (deadline - out.sent_s):.0f} ms"
            )
        return out.reply

    def send_windowed(self, command: int, channel: int = 0, payload: bytes = b"", window: int = 2) -> None:
        """Send one frame once fewer than ``window`` are outstanding (frames older than the
        reply timeout are given up: counted in ``timeouts``); its reply is handled by
        ``on_reply`` when it comes."""
        with self._cv:
            while len(self._outstanding) >= window and self.lost_reason is None:
                oldest = self._outstanding[0]
                left = oldest.sent_s + self.reply_timeout_s - time.perf_counter()
                if left <= 0:
                    self._outstanding.popleft()
                    oldest.lost = True
                    self.timeouts += 1
                    continue
                self._cv.wait(left)
        self._send(command, channel, payload)

    def _send(self, command: int, channel: int, payload: bytes) -> _Outstanding:
        address = make_address(command, channel)
        with self._tx_lock:
            self._check_alive()
            wait_s = self._last_tx_s + self.tx_gap_s - time.perf_counter()
            if wait_s > 0:
                time.sleep(wait_s)
            index = self.index.next()
            frame = encode_frame(index, address, payload)
            out = _Outstanding(index, address, time.perf_counter())
            with self._cv:
                self._outstanding.append(out)
            try:
                self._serial.write(frame)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                self._lose(f"port closed or device gone (on write): {exc}")
                self._check_alive()
            self._last_tx_s = out.sent_s = time.perf_counter()
            self.sent += 1
            return out

    def _check_alive(self) -> None:
        if self.lost_reason is not None:
            raise ConnectionLostError(f"SVH on {self.port}: the link is lost ({self.lost_reason}); reconnect")
        if self._serial is None:
            raise ConnectionLostError(f"SVH on {self.port}: the port is not open; call connect() first")

    def _lose(self, reason: str) -> None:
        with self._cv:
            if self.lost_reason is None:
                self.lost_reason = reason
                log.error("SVH on %s: %s", self.port, reason)
            self._cv.notify_all()

    # ------------------------------------------------------------------ RX
    def _read_loop(self) -> None:
        ser = self._serial
        while not self._stop.is_set():
            try:
                data = ser.read(max(1, ser.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():
                    self._lose(f"port closed or device gone: {exc}")
                return
            if not data:
                if self.parser.in_frame:  # silence inside a frame: its rest never comes
                    self.truncated += 1
                    self.parser.reset()
                continue
            for frame in self.parser.feed(data):
                self._on_frame(frame)

    def _match(self, frame: Frame) -> int | None:
        for k, out in enumerate(self._outstanding):
            if out.address == frame.address and (out.index == frame.index or not self.match_index):
                return k
        return None

    def _on_frame(self, frame: Frame) -> None:
        with self._cv:
            k = self._match(frame)
            if k is None:
                indices = [o.index for o in self._outstanding]
                if frame.index in indices:
                    key, why = "address", f"address mismatch for index {frame.index}"
                elif not indices or 0 < (indices[0] - frame.index) % 255 < 128:
                    key, why = "late", f"index {frame.index} was given up (a late reply)"
                else:
                    key, why = "index", f"index {frame.index} matches none outstanding {indices} (out of order)"
            else:
                out = self._outstanding[k]
        if k is None:
            self._unexpected(key, why, frame)
            return
        if self.on_reply is not None:
            try:
                self.on_reply(frame)
            except HardwareError as exc:  # an undecodable reply: counted, never parsed into state
                self._unexpected("payload", f"bad payload: {exc}", frame)
                return
        with self._cv:
            if out not in self._outstanding:  # given up meanwhile: its data is true, but late
                self.unexpected["late"] += 1
                return
            while self._outstanding[0] is not out:
                skipped = self._outstanding.popleft()  # answered out of order or never: lost
                skipped.lost = True
                self.timeouts += 1
            self._outstanding.popleft()
            out.reply = frame
            self.received += 1
            self._cv.notify_all()

    def _unexpected(self, key: str, reason: str, frame: Frame) -> None:
        self.unexpected[key] += 1
        n = self.unexpected[key]
        if n in (1, 10, 100) or n % 1000 == 0:  # counted always, logged sparsely
            log.warning("SVH on %s: dropped a frame (index %d, address 0x%02X): %s (%s: %d so far)", self.port,
                        frame.index, frame.address, reason, key, n)
