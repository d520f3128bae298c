"""Fixed-layout CDR for the hot paths: an encoder or decoder built once per topic, whose
bytes equal ``teleop.bus.codec``'s general ones (checked against rosbags where it encodes).
``codec.JointStateEncoder`` is the first of these; here the hand node's pose encoder (the
command inboxes decode through ``codec.decode_joint_state``, which keeps each topic's layout)."""

from __future__ import annotations

import struct

import numpy as np

from teleop.bus import codec

_POSE = struct.Struct("<7d")


class PoseStampedEncoder:
    """CDR bytes of PoseStampeds with a fixed ``frame_id``: little-endian CDR, stamp, the
    frame id string (aligned 4), then position x, y, z and orientation x, y, z, w as float64
    (aligned 8); built once, checked against rosbags' bytes of a probe (``CodecError`` if
    they differ); ``encode`` writes the stamp and the 7 numbers into it (~30x faster)."""

    def __init__(self, frame_id: str = "world") -> None:
        raw = codec._ros_string(frame_id, "Header.frame_id").encode()
        out = bytearray(b"\x00\x01\x00\x00" + bytes(8) + codec._U32.pack(len(raw) + 1) + raw + b"\x00")
        out.extend(bytes(-(len(out) - 4) % 8))
        self._offset, self._buf = len(out), out + bytes(56)
        probe = (np.array([0.1, -0.2, 0.3]), np.array([0.5, 0.5, -0.5, 0.5]))
        expected = codec.encode(codec.POSE_STAMPED, codec.pose_stamped(*probe, stamp_s=1.5, frame_id=frame_id))
        if self.encode(*probe, 1.5) != expected:
            raise codec.CodecError(f"PoseStampedEncoder: the CDR layout for frame {frame_id!r} differs from rosbags'")

    def encode(self, pos_m, quat_wxyz, stamp_s: float) -> bytes:
        """The message's bytes (as ``codec.encode(codec.POSE_STAMPED, codec.pose_stamped(...))``)."""
        p = np.asarray(pos_m, dtype=float).reshape(-1)
        q = np.asarray(quat_wxyz, dtype=float).reshape(-1)
        if p.shape != (3,) or q.shape != (4,):
            raise codec.CodecError(f"pose_stamped: expected pos_m (3,) and quat_wxyz (4,), got {p.shape} and "
                                   f"{q.shape}")
        codec._STAMP.pack_into(self._buf, 4, *codec._sec_nanosec(stamp_s))
        _POSE.pack_into(self._buf, self._offset, p[0], p[1], p[2], q[1], q[2], q[3], q[0])
        return bytes(self._buf)

