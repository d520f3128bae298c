"""The recorder: every message under ``exograsp/**`` on a bus, bytes unchanged, into MCAP.

The bus callback only stamps the receive time and queues ``(key, payload, t_ns)``; a writer
thread validates, writes and flushes. ``log_time`` = receive time on the injected clock;
``publish_time`` = the sender's ``header.stamp`` for messages that start with a
``std_msgs/Header`` (read straight from the CDR bytes), else the receive time.
Crash safety: the writer closes a chunk at least every ``flush_period_s``, so ``kill -9``
loses at most that much (plus whatever was queued); ``recordings.repair`` recovers the rest.
Works the same on ``ZenohBus`` (real time) and ``LocalBus`` (lockstep).
"""

from __future__ import annotations

import logging
import queue
import struct
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field, fields
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Mapping

from hardware.clock import WallClock
from hardware.config import read_toml_table
from recordings.errors import RecordingError
from recordings.mcap_writer import GAPS_METADATA, RECORDER_STATS_METADATA, SESSION_METADATA, URDF_ATTACHMENT, SessionWriter
from teleop.bus import codec, topics

log = logging.getLogger(__name__)

_STOP = object()
_CDR_LE = b"\x00\x01"
_CDR_BE = b"\x00\x00"


#: Shortest silence of a periodic topic counted as a gap [s] (see ``Recorder._gap_ns``).
GAP_MIN_S = 0.1


@dataclass(frozen=True)
class RecorderConfig:
    """Recorder settings.

    key_expr: what to subscribe to (default every exograsp topic).
    compression: "zstd" (default), "lz4" or "none".
    chunk_size_bytes: a chunk closes when this much (uncompressed) is buffered (256 KiB).
    flush_period_s: a chunk also closes at least this often (0.25 s): the kill -9 loss bound.
    queue_size: messages the callback may queue ahead of the writer before it drops (200 000).
    validate: decode every payload with ``teleop.bus.codec`` and reject malformed ones (True),
        so the file stays readable by every MCAP/ROS 2 tool.
    fsync: also fsync at each flush (survives power loss, not only process death).
    extra_topics: key → msg_type for topics outside ``teleop.bus.topics.TOPICS``.
    """

    key_expr: str = "exograsp/**"
    compression: str = "zstd"
    chunk_size_bytes: int = 256 * 1024
    flush_period_s: float = 0.25
    queue_size: int = 200_000
    validate: bool = True
    fsync: bool = False
    extra_topics: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, values: Mapping[str, object]) -> "RecorderConfig":
        """From a TOML table such as ``[recorder] compression = "lz4"``; unknown keys are errors."""
        valid = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - valid)
        if unknown:
            raise RecordingError(f"unknown recorder settings {unknown}; valid: {', '.join(sorted(valid))}")
        return cls(**values)

    @classmethod
    def from_toml(cls, path: str | Path) -> "RecorderConfig":
        """The ``[recorder]`` table of a TOML file (or the whole file when it has none)."""
        return cls.from_dict(read_toml_table(path, "recorder", what="recorder config",
                                             error=RecordingError, fallback_to_top=True))

    def __post_init__(self) -> None:
        if not self.flush_period_s > 0:
            raise RecordingError(f"flush_period_s must be > 0 s, got {self.flush_period_s}")
        if self.queue_size < 1 or self.chunk_size_bytes < 1:
            raise RecordingError(f"queue_size and chunk_size_bytes must be >= 1, got {self.queue_size}, "
                                 f"{self.chunk_size_bytes}")


@dataclass
class TopicCounts:
    """Per-topic counters: received by the callback, written to the file, dropped (queue full),
    rejected (unknown topic or malformed payload)."""

    received: int = 0
    written: int = 0
    dropped: int = 0
    rejected: int = 0


def new_session_id(now: datetime | None = None) -> str:
    """``YYYYmmdd-HHMMSS-xxxxxx`` (UTC, random suffix): sortable and unique."""
    now = now or datetime.now(timezone.utc)
    return f"{now:%Y%m%d-%H%M%S}-{uuid.uuid4().hex[:6]}"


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


def _has_header(msgdef: str) -> bool:
    for line in msgdef.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            return line.split()[0] in ("std_msgs/Header", "std_msgs/msg/Header", "Header")
    return False


def _urdf_bytes(urdf: str | Path) -> bytes:
    if isinstance(urdf, Path) or not urdf.lstrip().startswith("<"):
        path = Path(urdf)
        try:
            return path.read_bytes()
        except OSError as exc:
            raise RecordingError(f"cannot read the hand URDF {path}: {exc}") from exc
    return urdf.encode()


class Recorder:
    """Records a bus into ``path`` (``.mcap``) until ``close()``.

    metadata: name → dict of session facts (operator, calibration, mapping, controller,
        object, ...): one MCAP Metadata record each, values JSON-encoded when not strings.
    clock: the injected clock (``hardware.clock``; default ``WallClock``); ``now_s() * 1e9`` is the log time.
    urdf: the hand's URDF (a path, or the XML text), stored as attachment ``hand.urdf``.
    session_id: stored in the ``exograsp.session`` record; default the file's stem (name
        files ``<new_session_id()>.mcap`` as ``exograsp record`` does).
    """

    URDF_ATTACHMENT = URDF_ATTACHMENT

    def __init__(
        self,
        bus,
        path: str | Path,
        metadata: Mapping[str, Mapping[str, object]] | None = None,
        clock=None,
        *,
        urdf: str | Path | None = None,
        config: RecorderConfig | None = None,
        session_id: str | None = None,
        force: bool = False,
    ) -> None:
        clock = WallClock() if clock is None else clock
        self.config = config or RecorderConfig()
        self.clock = clock
        self.session_id = session_id or Path(path).stem  # the file name is the id unless told
        self._codec = codec
        self._types = {k: spec.msg_type for k, spec in topics.TOPICS.items()}
        self._types.update(self.config.extra_topics)
        self._specs = topics.TOPICS
        for name, values in (metadata or {}).items():  # check everything before a file exists
            if not isinstance(values, Mapping):
                raise RecordingError(f"metadata[{name!r}] must be a dict of values, got {type(values).__name__}")
        urdf_data = None if urdf is None else _urdf_bytes(urdf)
        self._writer = SessionWriter(
            path, compression=self.config.compression, chunk_size_bytes=self.config.chunk_size_bytes, force=force
        )
        self.path = self._writer.path
        self.counts: dict[str, TopicCounts] = {}
        self._lock = threading.Lock()
        self._queue: queue.Queue = queue.Queue(maxsize=self.config.queue_size)
        self._accepting = True
        self._closed = False
        self._error: BaseException | None = None
        self._warned: Counter = Counter()
        self._header_types: dict[str, bool] = {}
        #: topic -> receive time of its newest message [ns]; topic -> [[from_ns, to_ns], ...]
        self._last_ns: dict[str, int] = {}
        self.gaps: dict[str, list[list[int]]] = {}

        t0_ns = self._now_ns()
        session = {
            "id": self.session_id,
            "started_utc": datetime.now(timezone.utc).isoformat(),
            "start_log_time_ns": t0_ns,
            "clock": type(clock).__name__,
            "software_version": _software_version(),
            "recorder_config": {k: v for k, v in self.config.__dict__.items() if k != "extra_topics"},
        }
        try:
            self._writer.add_metadata(SESSION_METADATA, session)
            for name, values in (metadata or {}).items():
                self._writer.add_metadata(str(name), values)
            if urdf_data is not None:
                self._writer.add_attachment(self.URDF_ATTACHMENT, urdf_data, "application/xml", t0_ns)
            self._writer.flush()
            self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
            self._thread.start()
            self._subscription = bus.subscribe(self.config.key_expr, self._on_message)
            log.info("recording %s to %s with %s", self.config.key_expr, self.path, self.config)
        except BaseException:
            if hasattr(self, "_thread"):
                self._queue.put(_STOP)
                self._thread.join()
            self._writer.close()  # a valid (empty) file rather than a truncated one
            raise

    # -- bus side (must stay short) -------------------------------------------------
    def _now_ns(self) -> int:
        return max(0, int(round(self.clock.now_s() * 1e9)))

    def _on_message(self, key: str, payload: bytes) -> None:
        if not self._accepting:
            return
        t_ns = self._now_ns()
        with self._lock:
            counts = self.counts.get(key)
            if counts is None:
                counts = self.counts[key] = TopicCounts()
            counts.received += 1
        try:
            self._queue.put_nowait((str(key), bytes(payload), t_ns))
        except queue.Full:
            with self._lock:
                counts.dropped += 1

    # -- writer thread -----------------------------------------------------------------
    def _run(self) -> None:
        period_s = self.config.flush_period_s
        next_flush = time.monotonic() + period_s
        try:
            while True:
                timeout = max(0.0, next_flush - time.monotonic())
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    self._write(*item)
                if time.monotonic() >= next_flush:
                    self._writer.flush(self.config.fsync)
                    next_flush = time.monotonic() + period_s
        except BaseException as exc:  # a dead writer must be reported by close(), not vanish
            log.exception("recorder writer thread failed")
            self._error = exc

    def _reject(self, key: str, why: str) -> None:
        with self._lock:
            self.counts[key].rejected += 1
        if self._warned[(key, why[:40])] < 3:
            self._warned[(key, why[:40])] += 1
            log.warning("recorder: rejected a message on %s: %s", key, why)

    def _write(self, key: str, payload: bytes, t_ns: int) -> None:
        msg_type = self._types.get(key)
        if msg_type is None:
            self._reject(key, "unknown topic (not in teleop.bus.topics.TOPICS nor RecorderConfig.extra_topics)")
            return
        if self.config.validate:
            try:
                if msg_type == self._codec.JOINT_STATE:  # the 1 kHz topics: read in place
                    self._codec.decode_joint_state(payload)
                else:
                    self._codec.decode(msg_type, payload)
            except Exception as exc:  # CodecError, or anything the deserialiser raises
                self._reject(key, f"malformed {msg_type} payload ({exc})")
                return
        if not self._writer.has_channel(key):
            msgdef = self._codec.msgdef_text(msg_type)
            self._header_types[key] = _has_header(msgdef)
            spec = self._specs.get(key)
            meta = {"msg_type": msg_type}
            if spec is not None:
                meta.update(rate_hz=str(spec.rate_hz), description=str(spec.description))
            self._writer.channel_id(key, msg_type, msgdef, meta)
        stamp_ns = header_stamp_ns(payload) if self._header_types[key] else None
        self._writer.write(key, payload, t_ns, t_ns if stamp_ns is None else stamp_ns)
        last = self._last_ns.get(key)
        if last is not None and t_ns - last > self._gap_ns(key):
            self.gaps.setdefault(key, []).append([last, t_ns])  # e.g. a node killed and restarted
        self._last_ns[key] = t_ns
        with self._lock:
            self.counts[key].written += 1

    def _gap_ns(self, key: str) -> int:
        """A silence longer than this on ``key`` is a gap: 20 periods of its nominal rate, at
        least ``GAP_MIN_S`` (topics without a rate: events, tools' own: never)."""
        spec = self._specs.get(key)
        if spec is None or not spec.rate_hz > 0:
            return 1 << 62
        return int(max(20.0 / spec.rate_hz, GAP_MIN_S) * 1e9)

    def open_gaps(self, now_ns: int) -> dict[str, list[list[int]]]:
        """``gaps`` plus, for each topic silent since longer than its threshold, the gap up to ``now_ns``."""
        out = {k: [list(g) for g in v] for k, v in self.gaps.items()}
        for key, last in self._last_ns.items():
            if now_ns - last > self._gap_ns(key):
                out.setdefault(key, []).append([last, now_ns])
        return out

    # -- lifecycle ------------------------------------------------------------------------
    def stats(self) -> dict[str, TopicCounts]:
        """A snapshot of the per-topic counters."""
        with self._lock:
            return {k: TopicCounts(**vars(v)) for k, v in sorted(self.counts.items())}

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread (disk full, ...), else None."""
        return self._error

    def pending(self) -> int:
        """Messages queued but not yet written."""
        return self._queue.qsize()

    def close(self) -> dict[str, TopicCounts]:
        """Stop receiving, write everything queued, store the counters, finish the file."""
        if self._closed:
            return self.stats()
        self._closed = True
        self._accepting = False
        try:
            self._subscription.close()
        except Exception:  # the bus may already be closed
            log.debug("recorder: unsubscribe failed", exc_info=True)
        self._queue.put(_STOP)
        self._thread.join()
        stats = self.stats()
        try:
            if self._error is None:
                stop_ns = self._now_ns()
                self._writer.add_metadata(
                    RECORDER_STATS_METADATA,
                    {"stop_log_time_ns": stop_ns, **{k: vars(v) for k, v in stats.items()}},
                )
                self._writer.add_metadata(GAPS_METADATA, self.open_gaps(stop_ns))
        finally:
            self._writer.close()
        if self._error is not None:
            raise RecordingError(f"{self.path}: the recorder's writer failed: {self._error}") from self._error
        return stats

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _software_version() -> str:
    try:
        return importlib_metadata.version("exograsp")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"
