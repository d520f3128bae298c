"""Reading a recording: topics, raw and decoded messages, metadata, attachments, episodes.

``Recording(path)`` checks the file first and raises ``RecordingError`` naming the file and
the problem: not an MCAP file (foreign), truncated (no footer/summary: run ``exograsp
recordings repair``), not written by exograsp (no ``exograsp.session`` record), or a channel
that is not ROS 2 CDR. Times are ``log_time`` in ns (the recorder's receive clock) unless
said otherwise; ``t_s`` values are seconds on the same clock.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from recordings.chunks import chunk_messages, ordered_chunks
from recordings.errors import RecordingError
from recordings.mcap_writer import MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING, SESSION_METADATA
from mcap.reader import make_reader
from tqdm import tqdm
from teleop.bus import codec
from teleop.bus.codec import stamp_seconds
from teleop.bus import topics as bus_topics
from recordings.episodes import load_episodes

MCAP_MAGIC = b"\x89MCAP0\r\n"
SIDECAR_SUFFIX = ".edits.mcap"

log = logging.getLogger(__name__)


def is_sidecar(path: str | Path) -> bool:
    """``<stem>.edits.mcap``: the edits of a recording, never a recording itself."""
    return Path(path).name.endswith(SIDECAR_SUFFIX)


@dataclass(frozen=True)
class RawMessage:
    topic: str
    msg_type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class JointStateSeries:
    """All messages of one JointState topic: names (J,), log_time_ns (N,), stamp_s (N,),
    position/velocity/effort (N, J) (NaN where a message left a field empty)."""

    topic: str
    names: tuple[str, ...]
    log_time_ns: np.ndarray
    stamp_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def index_at(self, t_ns: int) -> int:
        """Index of the newest message received at or before ``t_ns`` (``RecordingError`` if none)."""
        i = int(np.searchsorted(self.log_time_ns, t_ns, side="right")) - 1
        if i < 0:
            raise RecordingError(f"{self.topic}: no message at or before t = {t_ns * 1e-9:.6f} s")
        return i


def check_magic(path: Path) -> None:
    """``RecordingError`` unless ``path`` is a readable file starting with the MCAP magic."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open the recording: {exc}") from exc
    if head != MCAP_MAGIC:
        raise RecordingError(
            f"{path}: not an MCAP file (it starts with {head[:8].hex() or 'nothing'}, expected the "
            f"MCAP magic {MCAP_MAGIC.hex()}); give an exograsp .mcap recording"
        )


class Recording:
    """An exograsp MCAP recording opened for reading (see the module docstring for checks)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if is_sidecar(self.path):
            rec = self.path.with_name(self.path.name[: -len(SIDECAR_SUFFIX)] + ".mcap")
            raise RecordingError(f"{self.path}: the edits sidecar of {rec.name}, not a recording; give {rec}")
        check_magic(self.path)
        self._file = open(self.path, "rb")
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise

    def _open(self) -> None:
        """Read header and summary, and refuse what is not an exograsp recording."""
        try:
            self._reader = make_reader(self._file, validate_crcs=True)
            self.header = self._reader.get_header()
            self.summary = self._reader.get_summary()
        except Exception as exc:  # mcap raises InvalidMagic, EndOfFile, struct.error, ...
            raise RecordingError(
                f"{self.path}: damaged or truncated MCAP ({type(exc).__name__}: {exc}); "
                f"recover it with: exograsp recordings repair {self.path}"
            ) from exc
        if self.summary is None:
            raise RecordingError(
                f"{self.path}: MCAP without a summary (the recorder did not finish it); "
                f"recover it with: exograsp recordings repair {self.path}"
            )
        if self.header.profile != PROFILE:
            raise RecordingError(
                f"{self.path}: foreign MCAP: profile {self.header.profile!r}, expected {PROFILE!r} "
                "(an exograsp recording of ROS 2 CDR messages)"
            )
        self.channels = {}
        #: topic -> "encoding / schema encoding" of channels that are not ROS 2 CDR (skipped)
        self.foreign_channels: dict[str, str] = {}
        for ch in self.summary.channels.values():
            schema = self.summary.schemas.get(ch.schema_id)
            if ch.message_encoding != MESSAGE_ENCODING or schema is None or schema.encoding != SCHEMA_ENCODING:
                self.foreign_channels[ch.topic] = f"{ch.message_encoding} / {getattr(schema, 'encoding', None)}"
                log.warning("%s: channel %r is %s, not %s / %s: skipped", self.path, ch.topic,
                            self.foreign_channels[ch.topic], MESSAGE_ENCODING, SCHEMA_ENCODING)
                continue
            self.channels[ch.topic] = schema.name
        self._metadata = None
        if SESSION_METADATA not in self.metadata():
            raise RecordingError(
                f"{self.path}: not an exograsp recording (no {SESSION_METADATA!r} metadata record); "
                "it was not written by 'exograsp record'"
            )

    @property
    def mcap_reader(self):
        """The underlying ``mcap`` seeking reader (raw records: sequences, every channel)."""
        return self._reader

    def chunk_messages(self, index, channel_ids: set[int], start_ns: int | None = None, end_ns: int | None = None):
        """``recordings.chunks.chunk_messages`` of the chunk at ``index`` of this file."""
        return chunk_messages(self._file, index, channel_ids, start_ns, end_ns)

    # -- summary ----------------------------------------------------------------------
    @property
    def session_id(self) -> str:
        return self.metadata().get(SESSION_METADATA, {}).get("id", self.path.stem)

    @property
    def message_counts(self) -> dict[str, int]:
        stats = self.summary.statistics
        by_id = stats.channel_message_counts if stats else {}
        return {ch.topic: int(by_id.get(cid, 0)) for cid, ch in sorted(self.summary.channels.items())
                if ch.topic in self.channels}

    @property
    def start_ns(self) -> int:
        stats = self.summary.statistics
        return int(stats.message_start_time) if stats else 0

    @property
    def end_ns(self) -> int:
        stats = self.summary.statistics
        return int(stats.message_end_time) if stats else 0

    def metadata(self) -> dict[str, dict[str, str]]:
        """Every Metadata record: name → dict of strings (later records of a name win)."""
        if self._metadata is None:
            try:
                self._metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
            except Exception as exc:
                raise RecordingError(f"{self.path}: cannot read metadata records: {exc}") from exc
        return self._metadata

    def metadata_values(self, name: str) -> dict[str, object]:
        """Metadata record ``name`` with JSON values decoded (plain strings stay strings)."""
        out: dict[str, object] = {}
        for key, text in self.metadata().get(name, {}).items():
            try:
                out[key] = json.loads(text)
            except ValueError:
                out[key] = text
        return out

    def attachments(self) -> dict[str, bytes]:
        """Attachment name → bytes."""
        try:
            return {a.name: bytes(a.data) for a in self._reader.iter_attachments()}
        except Exception as exc:
            raise RecordingError(f"{self.path}: cannot read attachments: {exc}") from exc

    # -- messages -----------------------------------------------------------------------
    def raw_messages(self, topics: Sequence[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> Iterator[RawMessage]:
        """Messages in log-time order, bytes as recorded; only ``start_ns <= log_time < end_ns``
        when given (read chunk by chunk: memory does not grow with the file; non-overlapping
        chunks through ``recordings.chunks``, else the mcap reader's heap)."""
        try:
            wanted = list(topics) if topics else list(self.channels)  # foreign channels are skipped
            if not wanted:
                return
            by_id = {cid: (ch.topic, self.summary.schemas[ch.schema_id].name)
                     for cid, ch in self.summary.channels.items() if ch.topic in wanted}
            order = ordered_chunks(self.summary, set(by_id), start_ns, end_ns)
            if order is None:  # chunks overlap in time: the mcap reader's heap orders them
                for schema, channel, message in self._reader.iter_messages(
                        topics=wanted, starting_at=start_ns, ending_before=end_ns):
                    yield RawMessage(channel.topic, schema.name, message.log_time, message.publish_time, message.data)
                return
            ids = set(by_id)
            for index in order:
                for log_time, pub_time, cid, _, data in chunk_messages(self._file, index, ids, start_ns, end_ns):
                    topic, msg_type = by_id[cid]
                    yield RawMessage(topic, msg_type, log_time, pub_time, data)
        except RecordingError:
            raise
        except Exception as exc:
            raise RecordingError(
                f"{self.path}: damaged data ({type(exc).__name__}: {exc}); "
                f"recover it with: exograsp recordings repair {self.path}"
            ) from exc

    def messages(
        self, topics: Sequence[str] | None = None, progress: str | None = None,
        start_ns: int | None = None, end_ns: int | None = None,
    ) -> Iterator[tuple[RawMessage, object]]:
        """``(raw, decoded message)`` pairs, decoded with ``teleop.bus.codec``; ``progress``: the
        description of a tqdm bar (None: no bar); ``start_ns``/``end_ns`` as in ``raw_messages``."""
        counts = self.message_counts
        total = sum(counts.values()) if not topics else sum(counts.get(t, 0) for t in topics)
        for raw in tqdm(self.raw_messages(topics, start_ns, end_ns), total=total, desc=progress, unit="msg",
                        disable=None if progress else True, leave=False):
            yield raw, self.decode(raw)

    def decode(self, raw: RawMessage):
        """``raw`` decoded with ``teleop.bus.codec`` (``RecordingError`` naming it if it does not decode)."""
        try:
            return codec.decode(raw.msg_type, raw.data)
        except Exception as exc:
            raise RecordingError(
                f"{self.path}: message on {raw.topic} at {raw.log_time_ns} ns does not decode: {exc}"
            ) from exc

    def verify(self) -> int:
        """Read every chunk, checking its CRC (and that it decompresses); the number of
        messages read. ``RecordingError`` naming the damage otherwise."""
        try:
            return sum(1 for _ in self._reader.iter_messages())
        except Exception as exc:
            raise RecordingError(
                f"{self.path}: damaged data ({type(exc).__name__}: {exc}); "
                f"recover the intact chunks with: exograsp recordings repair {self.path}"
            ) from exc

    def latest(self, topic: str, t_ns: int, window_ns: int = 1_000_000_000):
        """``(log_time_ns, decoded message)`` of the newest message on ``topic`` received in
        ``[t_ns - window_ns, t_ns]``; None when there is none (or ``topic`` was not recorded)."""
        if topic not in self.channels:
            return None
        last = None
        for schema, _, message in self._reader.iter_messages(
            topics=[topic], starting_at=max(0, t_ns - window_ns), ending_at=t_ns
        ):
            last = (message.log_time, schema.name, message.data)
        return None if last is None else (last[0], codec.decode(last[1], last[2]))

    def joint_states(self, topic: str) -> JointStateSeries:
        """Every message of the JointState ``topic`` as arrays (``RecordingError`` if absent)."""
        if topic not in self.channels:
            raise RecordingError(f"{self.path}: no topic {topic!r}; recorded: {', '.join(self.channels) or 'none'}")
        return self.joint_state_series([topic])[topic]

    def joint_state_series(self, topics: Sequence[str], progress: str | None = None) -> dict[str, JointStateSeries]:
        """``joint_states`` of several topics in one pass over the file (absent topics skipped);
        ``progress`` as in ``messages``."""
        wanted = [t for t in topics if t in self.channels]
        other = [t for t in wanted if self.channels[t] != "sensor_msgs/msg/JointState"]
        if other:
            raise RecordingError(f"{self.path}: {other[0]} holds {self.channels[other[0]]}, not JointState")
        acc: dict[str, dict] = {t: {"names": None, "t": [], "stamp": [], "position": [], "velocity": [],
                                    "effort": []} for t in wanted}
        if not wanted:
            return {}
        for raw, msg in self.messages(wanted, progress):
            a = acc[raw.topic]
            if a["names"] is None:
                a["names"] = tuple(msg.name)
            elif tuple(msg.name) != a["names"]:
                raise RecordingError(f"{self.path}: {raw.topic}: joint names change at {raw.log_time_ns} ns")
            a["t"].append(raw.log_time_ns)
            a["stamp"].append(stamp_seconds(msg.header))
            n = len(a["names"])
            for key in ("position", "velocity", "effort"):
                v = np.asarray(getattr(msg, key), dtype=np.float64)
                a[key].append(v if v.size == n else np.full(n, np.nan))
        out = {}
        for topic, a in acc.items():
            n = len(a["names"] or ())
            arrays = {k: np.array(a[k], dtype=np.float64).reshape(-1, n) for k in ("position", "velocity", "effort")}
            out[topic] = JointStateSeries(topic, a["names"] or (), np.array(a["t"], dtype=np.int64),
                                          np.array(a["stamp"], dtype=np.float64), **arrays)
        return out

    def pose_series(self, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(log_time_ns (N,), pos_m (N, 3), quat_wxyz (N, 4))`` of a PoseStamped topic."""
        t, pos, quat = [], [], []
        for raw, msg in self.messages([topic]) if topic in self.channels else ():
            p, q, _ = codec.pose_arrays(msg)
            t.append(raw.log_time_ns)
            pos.append(p)
            quat.append(q)
        return np.array(t, dtype=np.int64), np.array(pos).reshape(-1, 3), np.array(quat).reshape(-1, 4)

    def events(self, topic: str | None = None) -> list[dict]:
        """Session events (JSON objects) with ``log_time_ns`` added; malformed ones skipped
        with ``"kind": "invalid"`` so they stay visible."""
        topic = topic or bus_topics.EVENTS
        if topic not in self.channels:
            return []
        out = []
        for raw, msg in self.messages([topic]):
            try:
                event = json.loads(msg.data)
                if not isinstance(event, dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                event = {"kind": "invalid", "error": str(exc), "text": msg.data}
            event["log_time_ns"] = raw.log_time_ns
            out.append(event)
        return out

    def episodes(self):
        """The session's episodes with every edit of its sidecar applied (``recordings.episodes``)."""
        return load_episodes(self)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
