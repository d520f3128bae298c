"""The serial link to an SVH: one reader thread, one writer at a time, one reply per frame.

``transact(command, channel, payload)`` holds the TX lock, sends one frame with the next
index, and waits (``reply_timeout_s``) for the reply with the same address and index; the
lock also keeps every TX at least ``tx_gap_s`` (782 µs, the vendor's guard) after the
previous one, so frames never interleave and the hand is never flooded.

The reader thread parses every byte that arrives (``FrameParser``): a frame with a bad
checksum or length is counted and dropped; a valid frame that is not the awaited reply (a
late reply, one out of order, an unknown address) is counted in ``unexpected`` and
dropped. A frame left unfinished when the next request goes out (a truncated reply) is
counted in ``truncated`` and discarded, so it cannot swallow the next reply. The awaited
reply goes to ``on_reply`` (in the reader thread) before
``transact`` returns it. A closed or vanished port ends the reader and makes every later
call raise ``ConnectionLostError``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

import serial

from hardware.errors import ConnectionLostError, HardwareError
from hardware.svh_serial.framing import Frame, FrameParser, IndexCounter, encode_frame, make_address

log = logging.getLogger(__name__)

BAUDRATE = 921600
#: The vendor's pause after every TX ("the hardware will die" without it).
TX_GAP_S = 782e-6


class ReplyTimeoutError(ConnectionLostError):
    """No valid reply to one frame within the reply timeout."""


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
        self._awaited: tuple[int, int] | None = None
        self._reply: Frame | None = None
        self._last_tx_s = 0.0
        self._stop = threading.Event()
        self._resync = threading.Event()
        self._reader: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        try:
            self._serial = serial.Serial(self.port, self.baudrate, bytesize=8, parity="N", stopbits=1,
                                         timeout=0.05, rtscts=False, xonxoff=False)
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

    def reset_counts(self) -> None:
        """Restart the index at 0 and the sent/received counts (every connect attempt)."""
        with self._tx_lock:
            self.index.reset()
            self.sent = self.received = 0

    @property
    def rejected(self) -> int:
        """Frames received and dropped: bad checksum or length, or not the awaited reply."""
        return self.parser.rejected + sum(self.unexpected.values())

    # ------------------------------------------------------------------ TX
    def transact(self, command: int, channel: int = 0, payload: bytes = b"",
                 timeout_s: float | None = None) -> Frame:
        """Send one frame and return its reply; ``ReplyTimeoutError`` when none comes,
        ``ConnectionLostError`` when the port is gone."""
        address = make_address(command, channel)
        with self._tx_lock:
            self._check_alive()
            wait_s = self._last_tx_s + self.tx_gap_s - time.perf_counter()
            if wait_s > 0:
                time.sleep(wait_s)
            if self.parser.in_frame:  # a truncated frame: its rest never comes, start afresh
                self._resync.set()
            index = self.index.next()
            frame = encode_frame(index, address, payload)
            with self._cv:
                self._awaited, self._reply = (index, address), None
            try:
                self._serial.write(frame)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                self._lose(f"write failed: {exc}")
                self._check_alive()
            self._last_tx_s = time.perf_counter()
            self.sent += 1
            deadline = self._last_tx_s + (self.reply_timeout_s if timeout_s is None else timeout_s)
            with self._cv:
                while self._reply is None and self.lost_reason is None:
                    left = deadline - time.perf_counter()
                    if left <= 0:
                        break
                    self._cv.wait(left)
                reply, self._awaited = self._reply, None
            if reply is None:
                self._check_alive()
                self.timeouts += 1
                raise ReplyTimeoutError(
                    f"SVH on {self.port}: no reply to command 0x{command:02X} channel {channel} (index {index}) "
                    f"within {1e3 * (deadline - self._last_tx_s):.0f} ms"
                )
            return reply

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
            if self._resync.is_set():
                self._resync.clear()
                if self.parser.in_frame:
                    self.truncated += 1
                    self.parser.reset()
            if data:
                for frame in self.parser.feed(data):
                    self._on_frame(frame)

    def _on_frame(self, frame: Frame) -> None:
        with self._cv:
            awaited = self._awaited
        if awaited is None:
            self._unexpected("late", "no request outstanding", frame)
            return
        index, address = awaited
        if frame.address != address:
            self._unexpected("address", f"address mismatch (awaited 0x{address:02X})", frame)
            return
        if self.match_index and frame.index != index:
            self._unexpected("index", f"index mismatch, out of order (awaited {index})", frame)
            return
        if self.on_reply is not None:
            try:
                self.on_reply(frame)
            except HardwareError as exc:  # an undecodable reply: counted, never parsed into state
                self._unexpected("payload", f"bad payload: {exc}", frame)
                return
        with self._cv:
            if self._awaited == awaited:
                self._reply = frame
                self.received += 1
                self._cv.notify_all()

    def _unexpected(self, key: str, reason: str, frame: Frame) -> None:
        self.unexpected[key] += 1
        n = self.unexpected[key]
        if n in (1, 10, 100) or n % 1000 == 0:  # counted always, logged sparsely
            log.warning("SVH on %s: dropped a frame (index %d, address 0x%02X): %s (%s: %d so far)", self.port,
                        frame.index, frame.address, reason, key, n)
