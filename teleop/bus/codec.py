"""ROS 2 messages as CDR bytes: the payload format of every exograsp topic.

Each Zenoh payload is one CDR-encoded ROS 2 (Humble) message, serialised by rosbags'
typestore, so the recorder can write the bytes unchanged into MCAP next to the schema text
from ``msgdef_text`` and any ROS 2 tool (Foxglove, Rerun, ``ros2 bag``) decodes them.

Helpers build and unpack the three types the bus uses::

    sensor_msgs/msg/JointState     joint_state(...)  / joint_state_arrays(msg)
    std_msgs/msg/String            string_msg(text)  / msg.data
                                   json_payload(obj) / json_from_payload(data)   (bytes, one JSON value)
    geometry_msgs/msg/PoseStamped  pose_stamped(...) / pose_arrays(msg)

``JointStateEncoder`` is the hot path of fixed-size JointStates (the nodes' topics, up to
1 kHz): the CDR bytes are laid out once for fixed names and fields, and each message only
writes its stamp and values into them (the same bytes as rosbags' serialiser, tested).

Every other type of the Humble typestore works with ``encode``/``decode`` as well.
Malformed payloads raise ``CodecError``; a node counts them in a ``RejectCounter``.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from rosbags.typesys import Stores, get_typestore

from teleop.errors import CodecError

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"

_STORE = get_typestore(Stores.ROS2_HUMBLE)
_CDR_HEADERS = (b"\x00\x00", b"\x00\x01")  # big / little endian plain CDR


def _msg_class(msg_type: str):
    try:
        return _STORE.types[msg_type]
    except KeyError:
        raise CodecError(
            f"unknown ROS 2 message type {msg_type!r}; expected a Humble type such as "
            f"{JOINT_STATE!r}, {STRING!r} or {POSE_STAMPED!r}"
        ) from None


def msg_class(msg_type: str):
    """The rosbags dataclass of ``msg_type`` (e.g. to build messages field by field)."""
    return _msg_class(msg_type)


def encode(msg_type: str, msg) -> bytes:
    """CDR bytes (little endian, with the 4-byte encapsulation header) of ``msg``."""
    _msg_class(msg_type)
    got = getattr(msg, "__msgtype__", type(msg).__name__)
    if got != msg_type:
        raise CodecError(f"cannot encode a {got!r} as {msg_type!r}: build it with the matching helper")
    try:
        return bytes(_STORE.serialize_cdr(msg, msg_type))
    except Exception as exc:  # rosbags raises struct/attribute/type errors for bad fields
        raise CodecError(f"cannot encode {msg_type!r}: {type(exc).__name__}: {exc}") from None


def decode(msg_type: str, data: bytes):
    """The message of type ``msg_type`` in ``data``; ``CodecError`` when ``data`` is not
    exactly one CDR-encoded ``msg_type`` (empty, truncated, trailing bytes, garbage)."""
    _msg_class(msg_type)
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CodecError(f"{msg_type!r} payload must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 4 or data[:2] not in _CDR_HEADERS:
        raise CodecError(
            f"{msg_type!r} payload of {len(data)} bytes does not start with a CDR encapsulation "
            f"header (00 00 or 00 01), it starts with {data[:4].hex() or 'nothing'}: "
            "publish bytes from teleop.bus.codec.encode or another ROS 2 CDR serialiser"
        )
    try:
        return _STORE.deserialize_cdr(data, msg_type)
    except Exception as exc:  # SerdeError, struct.error, UnicodeDecodeError, MemoryError, ...
        raise CodecError(
            f"malformed {msg_type!r} payload ({len(data)} bytes): {type(exc).__name__}: {exc}"
        ) from None


@lru_cache(maxsize=None)
def msgdef_text(msg_type: str) -> str:
    """The ``ros2msg`` schema text of ``msg_type``: its own fields, then each dependency
    after a line of 80 ``=`` and ``MSG: pkg/Name``, as MCAP's ROS 2 profile stores it."""
    _msg_class(msg_type)
    text, _ = _STORE.generate_msgdef(msg_type, ros_version=2)
    return text


def _sec_nanosec(stamp_s: float) -> tuple[int, int]:
    if not math.isfinite(stamp_s) or stamp_s < 0:
        raise CodecError(f"stamp_s must be a finite time >= 0 s, got {stamp_s!r}")
    sec = int(math.floor(stamp_s))
    nanosec = int(round((stamp_s - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return sec, nanosec


def _stamp(stamp_s: float):
    sec, nanosec = _sec_nanosec(stamp_s)
    return _msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def _header(stamp_s: float, frame_id: str = ""):
    return _msg_class("std_msgs/msg/Header")(stamp=_stamp(stamp_s), frame_id=_ros_string(frame_id, "Header.frame_id"))


def stamp_seconds(header) -> float:
    """``header.stamp`` in seconds."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _ros_string(text, what: str) -> str:
    text = str(text)
    if "\x00" in text:
        raise CodecError(f"{what}: ROS 2 strings end at the first NUL character, and {text!r} has one; "
                         "remove it (or escape it, e.g. with json.dumps)")
    return text


def _f64(values, what: str) -> np.ndarray:
    try:
        return np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))
    except (TypeError, ValueError) as exc:
        raise CodecError(f"JointState.{what}: expected numbers, got {values!r} ({exc})") from None


def joint_state(names, position=(), velocity=(), effort=(), stamp_s: float = 0.0, frame_id: str = ""):
    """A ``sensor_msgs/msg/JointState``; each of position/velocity/effort is empty or
    (len(names),); with no names (positional commands) any lengths are accepted."""
    names = [_ros_string(n, "JointState.name") for n in names]
    fields = {"position": _f64(position, "position"), "velocity": _f64(velocity, "velocity"),
              "effort": _f64(effort, "effort")}
    for what, v in fields.items():
        if names and v.size not in (0, len(names)):
            raise CodecError(f"JointState.{what}: expected 0 or {len(names)} values (one per name), got {v.size}")
    return _msg_class(JOINT_STATE)(header=_header(stamp_s, frame_id), name=names, **fields)


_JS_FIELDS = ("position", "velocity", "effort")
_STAMP = struct.Struct("<iI")


class JointStateEncoder:
    """CDR bytes of JointStates with fixed ``names`` and ``fields`` (a subset of position,
    velocity, effort carrying one value per name; the others empty), ``frame_id`` "".

    Little-endian CDR after the 4-byte encapsulation header, alignment counted from its
    end: stamp ``int32 sec, uint32 nanosec``; each string ``uint32 length+1`` (aligned 4),
    bytes, NUL; each sequence ``uint32 count`` (aligned 4), then float64 values aligned 8.
    The layout is built once and checked against rosbags' bytes of a probe message (a
    ``CodecError`` if they differ); ``encode`` writes the stamp and values into it."""

    def __init__(self, names, fields=("position",)) -> None:
        self.names = tuple(_ros_string(n, "JointState.name") for n in names)
        unknown = set(fields) - set(_JS_FIELDS)
        if unknown:
            raise CodecError(f"JointStateEncoder: unknown fields {sorted(unknown)}; valid: {', '.join(_JS_FIELDS)}")
        self.fields = tuple(f for f in _JS_FIELDS if f in fields)
        n = len(self.names)
        out = bytearray(b"\x00\x01\x00\x00")

        def align(k: int) -> None:
            out.extend(b"\x00" * (-(len(out) - 4) % k))

        def string(text: str) -> None:
            raw = text.encode()
            align(4)
            out.extend(struct.pack("<I", len(raw) + 1) + raw + b"\x00")

        out.extend(bytes(8))  # stamp
        string("")  # frame_id
        align(4)
        out.extend(struct.pack("<I", n))
        for name in self.names:
            string(name)
        offsets = {}
        for f in _JS_FIELDS:
            size = n if f in self.fields else 0
            align(4)
            out.extend(struct.pack("<I", size))
            if size:
                align(8)
                offsets[f] = len(out)
                out.extend(bytes(8 * size))
        self._buf = out
        self._views = {f: np.frombuffer(out, dtype="<f8", count=n, offset=o) for f, o in offsets.items()}
        probe = {f: np.arange(n) + 0.25 * (i + 1) for i, f in enumerate(self.fields)}
        expected = encode(JOINT_STATE, joint_state(self.names, stamp_s=1.5, **probe))
        if self.encode(1.5, **probe) != expected:
            raise CodecError(f"JointStateEncoder: the CDR layout of {n} names {self.fields} differs from rosbags'")

    def encode(self, stamp_s: float, position=None, velocity=None, effort=None) -> bytes:
        """The message's bytes; each of ``fields`` must be given (len(names) numbers)."""
        _STAMP.pack_into(self._buf, 4, *_sec_nanosec(stamp_s))
        for f, values in (("position", position), ("velocity", velocity), ("effort", effort)):
            view = self._views.get(f)
            if view is None:
                continue
            if getattr(values, "shape", None) != view.shape:
                values = _f64(values, f)
                if values.shape != view.shape:
                    raise CodecError(f"JointState.{f}: expected {view.size} values (one per name), got {values.size}")
            view[:] = values
        return bytes(self._buf)


@dataclass(frozen=True)
class JointStateArrays:
    """A JointState as plain data: names (N,), position/velocity/effort (N,) or (0,)."""

    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    stamp_s: float


def joint_state_arrays(msg) -> JointStateArrays:
    """Unpack a decoded JointState into float64 arrays (copies, safe to keep)."""
    return JointStateArrays(
        names=tuple(msg.name),
        position=np.array(msg.position, dtype=np.float64),
        velocity=np.array(msg.velocity, dtype=np.float64),
        effort=np.array(msg.effort, dtype=np.float64),
        stamp_s=stamp_seconds(msg.header),
    )


_U32 = struct.Struct("<I")
_F8 = np.dtype("<f8")
#: payload size -> the layout of the last JointState of that size decoded (``_joint_state_layout``)
_LAYOUTS: dict[int, tuple] = {}


def decode_joint_state(data) -> JointStateArrays:
    """``joint_state_arrays(decode(JOINT_STATE, data))`` without building the message: a
    little-endian CDR payload is read in place (the hot path of every node's inbox); any
    other (big endian, not CDR) takes the general decoder. ``CodecError`` for a payload that
    is not exactly one JointState (truncated, trailing bytes, bad UTF-8).

    A topic's messages share their layout (frame id, names, where each field's values lie):
    it is parsed once and kept per payload size (``_LAYOUTS``); a payload with the same bytes
    from the frame id to the first count, and the same counts, is read with it."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise CodecError(f"{JOINT_STATE!r} payload must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) < 4 or data[:2] != b"\x00\x01":
        return joint_state_arrays(decode(JOINT_STATE, data))
    layout = joint_state_layout(data)
    sec, nanosec = _STAMP.unpack_from(data, 4)
    values = [np.frombuffer(data, _F8, count, p).astype(np.float64) if count else np.zeros(0)
              for _, count, p in layout[3]]
    return JointStateArrays(layout[2], *values, stamp_s=sec + nanosec * 1e-9)


def joint_state_layout(data: bytes) -> tuple:
    """The checked layout of the little-endian JointState payload ``data`` (``bytes``) as
    ``_joint_state_layout`` gives it, reused from ``_LAYOUTS`` when it fits; ``CodecError``
    when ``data`` is not exactly one JointState. Validation without building arrays (the
    recorder's check of every 1 kHz message)."""
    layout = _LAYOUTS.get(len(data))
    if (layout is None or data[12:layout[0]] != layout[1]
            or any(_U32.unpack_from(data, at)[0] != count for at, count, _ in layout[3])):
        layout = _joint_state_layout(data)
    return layout


def _joint_state_layout(data: bytes) -> tuple:
    """``(offset after the names, data[12:offset], names, ((count offset, count, values offset)
    per field))`` of a little-endian JointState payload, checked, and kept in ``_LAYOUTS``."""
    end = len(data)

    def string(p: int) -> tuple[str, int]:
        p += -(p - 4) % 4
        (size,) = _U32.unpack_from(data, p)
        if size == 0 or p + 4 + size > end:
            raise ValueError(f"a string of {size} bytes at byte {p} does not fit")
        if data[p + 3 + size] != 0:
            raise ValueError(f"missing string terminator at byte {p + 3 + size}")
        return data[p + 4:p + 3 + size].decode(), p + 4 + size

    try:
        _STAMP.unpack_from(data, 4)
        _frame_id, p = string(12)
        p += -(p - 4) % 4
        (n_names,) = _U32.unpack_from(data, p)
        p += 4
        names = []
        for _ in range(n_names):
            name, p = string(p)
            names.append(name)
        names_end, fields = p, []
        for _ in _JS_FIELDS:
            p += -(p - 4) % 4
            (count,) = _U32.unpack_from(data, p)
            count_at, p = p, p + 4
            if count:
                p += -(p - 4) % 8
                if p + 8 * count > end:
                    raise ValueError(f"{count} values at byte {p} do not fit")
            fields.append((count_at, count, p))
            p += 8 * count
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        raise CodecError(f"malformed {JOINT_STATE!r} payload ({len(data)} bytes): {type(exc).__name__}: {exc}") from None
    if not 0 <= end - p <= 3:  # (up to 3 bytes of padding, as rosbags accepts)
        raise CodecError(f"malformed {JOINT_STATE!r} payload ({len(data)} bytes): {end - p} trailing bytes")
    if len(_LAYOUTS) >= 64:
        _LAYOUTS.clear()
    _LAYOUTS[end] = layout = (names_end, data[12:names_end], tuple(names), tuple(fields))
    return layout


def string_msg(text: str):
    """A ``std_msgs/msg/String`` carrying ``text`` (exograsp puts one JSON object in it)."""
    return _msg_class(STRING)(data=_ros_string(text, "String.data"))


def json_payload(obj, **dumps_kwargs) -> bytes:
    """CDR bytes of a ``std_msgs/msg/String`` carrying ``json.dumps(obj)`` (STATUS, EVENTS)."""
    return string_payload(json.dumps(obj, **dumps_kwargs))


def string_payload(text: str) -> bytes:
    """CDR bytes of a ``std_msgs/msg/String`` carrying ``text``, laid out directly (the
    same bytes as ``encode(STRING, string_msg(text))``, 10x faster): the little-endian
    encapsulation header, the uint32 length with the NUL, the UTF-8 bytes, the NUL."""
    data = _ros_string(text, "String.data").encode()
    return b"\x00\x01\x00\x00" + _U32.pack(len(data) + 1) + data + b"\x00"


def json_from_payload(data: bytes):
    """The JSON value carried by a ``std_msgs/msg/String`` payload; ``CodecError`` when
    the CDR or the JSON is malformed."""
    text = decode(STRING, data).data
    try:
        return json.loads(text)
    except ValueError as exc:
        raise CodecError(f"{STRING!r} payload is not one JSON value: {exc}") from None


def pose_stamped(pos_m, quat_wxyz, stamp_s: float = 0.0, frame_id: str = "world"):
    """A ``geometry_msgs/msg/PoseStamped`` from a position (3,) [m] and a unit quaternion
    (4,) in w, x, y, z order (ROS stores x, y, z, w)."""
    p = np.asarray(pos_m, dtype=float).reshape(-1)
    q = np.asarray(quat_wxyz, dtype=float).reshape(-1)
    if p.shape != (3,) or q.shape != (4,):
        raise CodecError(f"pose_stamped: expected pos_m (3,) and quat_wxyz (4,), got {p.shape} and {q.shape}")
    point = _msg_class("geometry_msgs/msg/Point")(x=p[0], y=p[1], z=p[2])
    quat = _msg_class("geometry_msgs/msg/Quaternion")(x=q[1], y=q[2], z=q[3], w=q[0])
    pose = _msg_class("geometry_msgs/msg/Pose")(position=point, orientation=quat)
    return _msg_class(POSE_STAMPED)(header=_header(stamp_s, frame_id), pose=pose)


def pose_arrays(msg) -> tuple[np.ndarray, np.ndarray, float]:
    """``(pos_m (3,), quat_wxyz (4,), stamp_s)`` of a decoded PoseStamped."""
    p, q = msg.pose.position, msg.pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z]), stamp_seconds(msg.header)


class RejectCounter:
    """Counts rejected messages per reason and logs them without flooding the log: the
    first ``log_first`` rejections of each reason, then every ``log_every``-th."""

    def __init__(self, logger: logging.Logger | None = None, log_first: int = 5, log_every: int = 1000):
        self.counts: Counter[str] = Counter()
        self.last_error: str = ""
        self._log = logger or logging.getLogger("teleop.reject")
        self._log_first, self._log_every = log_first, log_every

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def reject(self, reason: str, detail: str) -> None:
        """Count one rejection under ``reason`` (e.g. the topic key) and maybe log ``detail``."""
        self.counts[reason] += 1
        self.last_error = detail
        n = self.counts[reason]
        if n <= self._log_first or n % self._log_every == 0:
            self._log.warning("rejected message #%d on %s: %s", n, reason, detail)
