"""SVH serial framing: frame layout, the two checksums, the index counter, a byte parser.

Frame (every integer little-endian)::

    0x4C 0xAA | index u8 | address u8 | length u16 | payload (length bytes) | sum | xor

``address = channel << 4 | command``; ``sum`` = payload bytes summed mod 256, ``xor`` = the
payload bytes XORed: both checksums cover the payload only. Host payloads are zero-padded
to 64 bytes (72-byte frames). The index counts host frames mod 255 (0..254).

``FrameParser`` is the receiver's state machine (shared by the driver and the emulator):
bytes before a sync are skipped and counted, a frame whose checksums fail is counted and
**dropped** (the vendor driver still parses it; we never do), a ``length`` above
``max_length`` is a corrupted header: counted, and the parser resynchronises.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

SYNC1, SYNC2 = 0x4C, 0xAA
HEADER_BYTES = 6  # sync1 sync2 index address length(2)
PAYLOAD_BYTES = 64
FRAME_BYTES = HEADER_BYTES + PAYLOAD_BYTES + 2
INDEX_MODULUS = 255
#: Longest payload the parser accepts; longer means a corrupted length field.
MAX_LENGTH = 256


def checksums(payload: bytes) -> tuple[int, int]:
    """(sum of the payload bytes mod 256, XOR of the payload bytes)."""
    x = 0
    for b in payload:
        x ^= b
    return sum(payload) & 0xFF, x


def encode_frame(index: int, address: int, payload: bytes = b"", pad_to: int = PAYLOAD_BYTES) -> bytes:
    """One frame; ``payload`` zero-padded to ``pad_to`` bytes (64, as the host always sends)."""
    if not 0 <= index <= 255 or not 0 <= address <= 255:
        raise ValueError(f"index and address must be bytes (0..255), got {index}, {address}")
    if len(payload) > max(pad_to, MAX_LENGTH):
        raise ValueError(f"payload of {len(payload)} bytes is longer than {max(pad_to, MAX_LENGTH)}")
    data = payload + bytes(max(pad_to - len(payload), 0))
    s, x = checksums(data)
    return struct.pack("<BBBBH", SYNC1, SYNC2, index, address, len(data)) + data + bytes((s, x))


def make_address(command: int, channel: int = 0) -> int:
    if not 0 <= command <= 0xF or not 0 <= channel <= 0xF:
        raise ValueError(f"command and channel must be nibbles (0..15), got {command}, {channel}")
    return channel << 4 | command


class IndexCounter:
    """The host's TX index: 0, 1, …, 254, 0, … (mod 255); ``reset`` restarts at 0."""

    def __init__(self) -> None:
        self._next = 0

    def next(self) -> int:
        i = self._next
        self._next = (i + 1) % INDEX_MODULUS
        return i

    def reset(self) -> None:
        self._next = 0


@dataclass(frozen=True)
class Frame:
    index: int
    address: int
    payload: bytes

    @property
    def command(self) -> int:
        return self.address & 0x0F

    @property
    def channel(self) -> int:
        return self.address >> 4


_WAIT1, _WAIT2, _HEADER, _BODY = range(4)


class FrameParser:
    """Feed bytes, get whole checksum-valid frames. Counters: ``frames_ok``,
    ``bad_checksum``, ``bad_length``, ``skipped_bytes``."""

    def __init__(self, max_length: int = MAX_LENGTH) -> None:
        self.max_length = max_length
        self.frames_ok = 0
        self.bad_checksum = 0
        self.bad_length = 0
        self.skipped_bytes = 0
        self._state = _WAIT1
        self._buf = bytearray()
        self._need = 0

    @property
    def rejected(self) -> int:
        return self.bad_checksum + self.bad_length

    @property
    def in_frame(self) -> bool:
        """True while part of a frame has been read (a truncated frame leaves it True)."""
        return self._state != _WAIT1

    def feed(self, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        i, n = 0, len(data)
        while i < n:
            st = self._state
            if st == _WAIT1:
                j = data.find(SYNC1, i)
                if j < 0:
                    self.skipped_bytes += n - i
                    break
                self.skipped_bytes += j - i
                i = j + 1
                self._state = _WAIT2
            elif st == _WAIT2:
                b = data[i]
                i += 1
                if b == SYNC2:
                    self._state, self._buf, self._need = _HEADER, bytearray(), 4
                elif b != SYNC1:
                    self.skipped_bytes += 2
                    self._state = _WAIT1
            else:
                take = min(self._need - len(self._buf), n - i)
                self._buf += data[i : i + take]
                i += take
                if len(self._buf) < self._need:
                    break
                if st == _HEADER:
                    length = self._buf[2] | self._buf[3] << 8
                    if length > self.max_length:
                        self.bad_length += 1
                        self._state = _WAIT1
                        continue
                    self._state, self._need = _BODY, 4 + max(length, 1) + 2
                else:
                    out.extend(self._finish())
        return out

    def _finish(self) -> list[Frame]:
        buf = bytes(self._buf)
        self._state = _WAIT1
        length = buf[2] | buf[3] << 8
        payload = buf[4 : 4 + length]
        if checksums(payload) != (buf[-2], buf[-1]):
            self.bad_checksum += 1
            return []
        self.frames_ok += 1
        return [Frame(index=buf[0], address=buf[1], payload=payload)]

    def reset(self) -> None:
        """Forget a partly read frame (e.g. after a timeout)."""
        self._state, self._buf = _WAIT1, bytearray()
