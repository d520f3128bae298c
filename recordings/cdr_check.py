"""What the recorder reads of a CDR payload without decoding it: the header stamp, and
whether it is one well-formed message of its type (``check_payload``, cheaper than decoding)."""

from __future__ import annotations

import struct

from teleop.bus import codec

_CDR_LE = b"\x00\x01"
_CDR_BE = b"\x00\x00"


def header_stamp_ns(data: bytes) -> int | None:
    """``header.stamp`` of a CDR message whose first field is a ``std_msgs/Header``, in ns.

    Layout: 4-byte encapsulation (``00 01`` little, ``00 00`` big endian), then int32 sec,
    uint32 nanosec. None when the bytes are too short or the encapsulation is unknown.
    """
    if len(data) < 12:
        return None
    kind = data[:2]
    if kind == _CDR_LE:
        sec, nsec = struct.unpack_from("<iI", data, 4)
    elif kind == _CDR_BE:
        sec, nsec = struct.unpack_from(">iI", data, 4)
    else:
        return None
    if sec < 0 or nsec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nsec


def has_header(msgdef: str) -> bool:
    for line in msgdef.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return line.split()[0] in ("std_msgs/Header", "std_msgs/msg/Header", "Header")
    return False


def check_payload(msg_type: str, data: bytes, kept: tuple[int, bytes] | None) -> tuple[int, bytes] | None:
    """``CodecError`` (or the deserialiser's error) unless ``data`` is exactly one ``msg_type``;
    returns what to keep for the topic's next check (``kept``: what this one returned before).

    Little-endian JointStates: ``codec.joint_state_layout`` (the layout checked once per size,
    then its bytes and counts compared). Little-endian PoseStampeds: fully decoded once; a
    later payload of the same size and the same bytes from the frame id's length to its end
    has the same layout (only the stamp and the float64 fields differ, and any bytes are a
    float64), so it is as valid. Everything else: ``codec.decode``."""
    if data[:2] == _CDR_LE:
        if msg_type == codec.JOINT_STATE:
            codec.joint_state_layout(data)
            return kept
        if msg_type == codec.POSE_STAMPED:
            if kept is not None and len(data) == kept[0] and data[12:12 + len(kept[1])] == kept[1]:
                return kept
            codec.decode(msg_type, data)
            (frame_size,) = struct.unpack_from("<I", data, 12)
            return len(data), data[12:16 + frame_size]
    codec.decode(msg_type, data)
    return kept
