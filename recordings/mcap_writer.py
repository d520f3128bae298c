"""One MCAP file of ROS 2 messages: chunked, compressed, crash-tolerant.

``SessionWriter`` wraps ``mcap.writer.Writer`` with the ``ros2`` profile: one ``ros2msg``
schema per message type, one ``cdr`` channel per topic, payload bytes written as given.
``flush()`` closes the open chunk and pushes it to the OS, so a process killed after a
flush leaves every message written before it in complete chunks (``recordings.repair``
recovers them). Outputs are never overwritten unless ``force``.
"""

from __future__ import annotations

import io
import json
import logging
import os
import struct
from pathlib import Path
from typing import Mapping

from recordings.errors import OutputExistsError, RecordingError
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

log = logging.getLogger(__name__)

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
SESSION_METADATA = "exograsp.session"
RECORDER_STATS_METADATA = "exograsp.recorder_stats"
#: topic -> [[from_ns, to_ns], ...]: silences of a periodic topic (a node killed, the bus cut)
GAPS_METADATA = "exograsp.gaps"
URDF_ATTACHMENT = "hand.urdf"
COMPRESSIONS = ("zstd", "lz4", "none")
#: A Message record's head: opcode 0x05, record length, channel id, sequence, log and publish time.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_OPCODE, _MESSAGE_FIXED_BYTES = 0x05, 22


def _fast_parts(writer: Writer):
    """``(chunk builder, statistics, maybe-close-chunk)`` of ``mcap.writer.Writer`` when its
    internals are the ones ``SessionWriter.write`` appends to (mcap 1.x: checked here, and
    the file's bytes against ``add_message``'s in tests/test_recorder.py), else None."""
    chunk = getattr(writer, "_Writer__chunk_builder", None)
    stats = getattr(writer, "_Writer__statistics", None)
    maybe_close = getattr(writer, "_Writer__maybe_finalize_chunk", None)
    needed = ("num_messages", "message_start_time", "message_end_time", "message_indices", "record_writer")
    if chunk is None or stats is None or maybe_close is None or not all(hasattr(chunk, a) for a in needed):
        return None
    if not isinstance(getattr(chunk.record_writer, "_buffer", None), io.BytesIO) or not all(
            hasattr(stats, a) for a in ("message_count", "message_start_time", "message_end_time",
                                        "channel_message_counts")):
        return None
    return chunk, stats, maybe_close


def ensure_new_output(path: Path, force: bool) -> Path:
    """Refuse to overwrite ``path`` unless ``force``; create its parent folder."""
    path = Path(path)
    if path.is_dir():
        raise RecordingError(f"{path}: is a folder; give a file name")
    if path.exists() and not force:
        raise OutputExistsError(f"{path}: output exists; choose another name or pass --force to overwrite it")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"{path.parent}: cannot create the output folder: {exc.strerror or exc}") from None
    if not os.access(path.parent, os.W_OK):
        raise RecordingError(f"{path.parent}: the output folder is not writable")
    return path


def metadata_strings(values: Mapping[str, object]) -> dict[str, str]:
    """MCAP metadata values must be strings: keep strings, JSON-encode everything else."""
    out: dict[str, str] = {}
    for key, value in values.items():
        out[str(key)] = value if isinstance(value, str) else json.dumps(value, sort_keys=True, default=str)
    return out


class SessionWriter:
    """Writes a ``ros2``-profile MCAP file.

    ``compression`` in ``COMPRESSIONS``; ``chunk_size_bytes`` bounds the uncompressed chunk
    size (a chunk also closes at every ``flush()``). ``fast``: ``write`` appends each Message
    record to mcap's open chunk itself (one ``struct.pack``, 4x less Python than
    ``Writer.add_message``; the same bytes), where mcap's internals allow.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "zstd",
        chunk_size_bytes: int = 256 * 1024,
        force: bool = False,
        library: str = "exograsp",
        fast: bool = True,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise RecordingError(f"unknown compression {compression!r}; valid: {', '.join(COMPRESSIONS)}")
        self.path = ensure_new_output(Path(path), force)
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes, compression=kind)
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False
        self._fast = _fast_parts(self._writer) if fast else None

    def schema_id(self, msg_type: str, msgdef: str) -> int:
        """Register (once) the ``ros2msg`` schema ``msgdef`` for ``msg_type``."""
        if msg_type not in self._schemas:
            self._schemas[msg_type] = self._writer.register_schema(
                name=msg_type, encoding=SCHEMA_ENCODING, data=msgdef.encode()
            )
        return self._schemas[msg_type]

    def channel_id(self, topic: str, msg_type: str, msgdef: str, metadata: Mapping[str, str] | None = None) -> int:
        """Register (once) a ``cdr`` channel for ``topic`` carrying ``msg_type``."""
        if topic not in self._channels:
            sid = self.schema_id(msg_type, msgdef)
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=sid, metadata=dict(metadata or {})
            )
        return self._channels[topic]

    def has_channel(self, topic: str) -> bool:
        return topic in self._channels

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int, sequence: int = 0) -> None:
        """Append one message (``data`` unchanged) on an already registered channel."""
        if self._fast is not None:
            chunk, stats, maybe_close = self._fast
            channel, buf = self._channels[topic], chunk.record_writer._buffer
            offset = buf.tell()
            buf.write(_MESSAGE_HEAD.pack(_MESSAGE_OPCODE, _MESSAGE_FIXED_BYTES + len(data), channel, sequence,
                                         log_time_ns, publish_time_ns))
            buf.write(data)
            if chunk.num_messages == 0 or log_time_ns < chunk.message_start_time:
                chunk.message_start_time = log_time_ns
            if log_time_ns > chunk.message_end_time:
                chunk.message_end_time = log_time_ns
            index = chunk.message_indices.get(channel)
            if index is None:
                index = chunk.message_indices[channel] = MessageIndex(channel_id=channel, records=[])
            index.records.append((log_time_ns, offset))
            chunk.num_messages += 1
            if stats.message_count == 0 or log_time_ns < stats.message_start_time:
                stats.message_start_time = log_time_ns
            if log_time_ns > stats.message_end_time:
                stats.message_end_time = log_time_ns
            stats.channel_message_counts[channel] += 1
            stats.message_count += 1
            maybe_close()
            return
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(publish_time_ns),
            sequence=sequence,
        )

    def add_metadata(self, name: str, values: Mapping[str, object]) -> None:
        self._writer.add_metadata(name, metadata_strings(values))

    def add_attachment(self, name: str, data: bytes, media_type: str, log_time_ns: int = 0) -> None:
        self._writer.add_attachment(
            create_time=int(log_time_ns), log_time=int(log_time_ns), name=name, media_type=media_type, data=data
        )

    def flush(self, fsync: bool = False) -> None:
        """Close the open chunk and hand everything to the OS (``fsync``: to the disk too)."""
        self._writer.flush()
        if fsync:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        """Write the summary (indexes, statistics) and the footer; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            try:
                self._writer.finish()
            finally:
                self._file.close()
        except OSError as exc:  # a full disk, a file-size limit, a vanished mount
            raise RecordingError(f"{self.path}: cannot finish the file: {exc.strerror or exc}; the chunks written "
                                 f"before are kept: recover them with 'exograsp recordings repair {self.path}'") from exc

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
