"""The recorder: every message under ``exograsp/**`` on a bus, bytes unchanged, into MCAP.

Intake: on a ``ZenohBus`` samples wait in Zenoh's FIFO channel (``bus.fifo``) and a thread
waits on it (without the GIL) and takes what came, stamping the receive time: the time Zenoh
took each sample in when the bus stamps arrivals (``ZenohBus(stamp_arrivals=True)``, as
``exograsp record`` opens it; on the injected ``WallClock``: ``now - (unix_now - arrival)``,
``_clock_and_unix_ns``),
else when the intake took it (``arrival_stamped`` and ``intake_stamped`` count them, stored as
``log_times`` in the ``recorder_stats`` record); on a ``LocalBus`` the callback
stamps inside the put. Either appends ``(key, payload, t_ns)`` to a bounded deque (full:
dropped, counted); a writer thread takes it in batches every ``POLL_S``, validates
(``recordings.cdr_check``), writes and flushes: no Python per sample on Zenoh's threads, no
lock nor thread wake-up per message. ``log_time`` = receive time on the injected clock;
``publish_time`` = the sender's ``header.stamp`` for messages that start with a
``std_msgs/Header``, else the receive time. Crash safety: a chunk closes at least every
``flush_period_s``, so ``kill -9`` loses at most that much (plus whatever was queued);
``recordings.repair`` recovers the rest. Works the same on ``ZenohBus`` (real time) and ``LocalBus`` (lockstep).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections import Counter, deque
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Mapping

from hardware.clock import WallClock
from recordings.cdr_check import check_payload, has_header, header_stamp_ns
from recordings.errors import RecordingError
from recordings.mcap_writer import (
    GAPS_METADATA,
    RECORDER_STATS_METADATA,
    SESSION_METADATA,
    URDF_ATTACHMENT,
    SessionWriter,
)
from recordings.recorder_config import RecorderConfig
from teleop.bus import codec, topics

log = logging.getLogger(__name__)



#: Shortest silence of a periodic topic counted as a gap [s] (see ``Recorder._gap_ns``).
GAP_MIN_S = 0.1
#: The writer thread takes the queue this often [s], at most ``BATCH`` messages between two
#: looks at the clock (for the flush period).
POLL_S = 0.05
BATCH = 1024
#: On Zenoh, samples wait in its FIFO channel (at most ``FIFO_CAPACITY``) until the intake
#: thread takes them, up to ``TAKE`` at a time.
FIFO_CAPACITY = 65_536
TAKE = 64
#: Reads of the clock pair that turns Zenoh's arrival stamps into log times (``_clock_and_unix_ns``).
PAIR_TRIES, PAIR_WIDTH_NS = 8, 20_000


@dataclass
class TopicCounts:
    """Per-topic counters: received by the callback, written to the file, dropped (queue full),
    rejected (unknown topic or malformed payload)."""

    received: int = 0
    written: int = 0
    dropped: int = 0
    rejected: int = 0


class _Topic:
    """One topic's counters (``seen``: taken from the queue by the writer), type (None:
    unknown), gap threshold and newest receive time [ns], ``check_payload``'s ``layout``."""

    __slots__ = ("msg_type", "gap_ns", "seen", "written", "dropped", "rejected", "registered", "has_header",
                 "last_ns", "layout")

    def __init__(self, msg_type: str | None, gap_ns: int) -> None:
        self.msg_type, self.gap_ns = msg_type, gap_ns
        self.seen = self.written = self.dropped = self.rejected = 0
        self.registered = self.has_header = False
        self.last_ns, self.layout = None, None

    def counts(self) -> TopicCounts:
        return TopicCounts(self.seen + self.dropped, self.written, self.dropped, self.rejected)


def new_session_id(now: datetime | None = None) -> str:
    """``YYYYmmdd-HHMMSS-xxxxxx`` (UTC, random suffix): sortable and unique."""
    now = now or datetime.now(timezone.utc)
    return f"{now:%Y%m%d-%H%M%S}-{uuid.uuid4().hex[:6]}"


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

    def __init__(self, bus, path: str | Path, metadata: Mapping[str, Mapping[str, object]] | None = None,
                 clock=None, *, urdf: str | Path | None = None, config: RecorderConfig | None = None,
                 session_id: str | None = None, force: bool = False) -> None:
        clock = WallClock() if clock is None else clock
        self.config = config or RecorderConfig()
        self.clock = clock
        self.session_id = session_id or Path(path).stem  # the file name is the id unless told
        self._types = {k: spec.msg_type for k, spec in topics.TOPICS.items()}
        self._types.update(self.config.extra_topics)
        self._specs = topics.TOPICS
        for name, values in (metadata or {}).items():  # check everything before a file exists
            if not isinstance(values, Mapping):
                raise RecordingError(f"metadata[{name!r}] must be a dict of values, got {type(values).__name__}")
        urdf_data = None if urdf is None else _urdf_bytes(urdf)
        self._writer = SessionWriter(path, compression=self.config.compression,
                                     chunk_size_bytes=self.config.chunk_size_bytes, force=force)
        self.path = self._writer.path
        self._topics: dict[str, _Topic] = {}
        self._lock = threading.Lock()
        #: (key, payload, receive time [ns]); deque append/popleft are atomic: no lock per message
        self._queue: deque[tuple[str, bytes, int]] = deque()
        self._capacity = self.config.queue_size
        self._stop = threading.Event()
        self._accepting, self._closed = True, False
        self._error: BaseException | None = None
        self._warned: Counter = Counter()
        self.gaps: dict[str, list[list[int]]] = {}  # topic -> [[from_ns, to_ns], ...]
        #: messages stamped at their arrival in Zenoh (``ZenohFifo.take``) / when the intake took them
        self.arrival_stamped = self.intake_stamped = 0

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
            if hasattr(bus, "fifo"):  # Zenoh: samples wait in Zenoh's channel; a thread takes them
                self._fifo = self._subscription = bus.fifo(self.config.key_expr, FIFO_CAPACITY)
                self._intake = threading.Thread(target=self._run_intake, name="recorder-intake", daemon=True)
                self._intake.start()
            else:  # LocalBus: delivered inside the put, stamped there
                self._subscription = bus.subscribe(self.config.key_expr, self._on_message)
            log.info("recording %s to %s with %s", self.config.key_expr, self.path, self.config)
        except BaseException:
            self._stop.set()
            if hasattr(self, "_intake"):
                self._subscription.close()  # the intake's wait ends
            for thread in (getattr(self, "_thread", None), getattr(self, "_intake", None)):
                if thread is not None:
                    thread.join()
            self._writer.close()  # a valid (empty) file rather than a truncated one
            raise

    # -- bus side (must stay short) -------------------------------------------------
    def _now_ns(self) -> int:
        return max(0, int(round(self.clock.now_s() * 1e9)))

    def _on_message(self, key: str, payload: bytes) -> None:
        """Inside a LocalBus put: stamp and queue, nothing else; a full queue drops the message
        and counts it."""
        if not self._accepting:
            return
        if len(self._queue) < self._capacity:
            self._queue.append((str(key), bytes(payload), self._now_ns()))
        else:
            topic = self._topic(key)
            with self._lock:
                topic.dropped += 1

    def _run_intake(self) -> None:
        """Zenoh's channel to the queue: wait for a sample (Zenoh's ``recv``, the GIL released),
        take up to ``TAKE`` that came, stamp them with the receive time; a full queue drops and
        counts. Ends when the subscription is closed and its channel empty. Apart from the
        writer: a stalled disk drops messages here, never holds up Zenoh's threads."""
        take, queue, capacity = self._fifo.take, self._queue, self._capacity
        by_arrival, unix_ns = isinstance(self.clock, WallClock), time.time_ns
        try:
            while got := take(TAKE, wait=True):
                t_ns, now_unix_ns = self._clock_and_unix_ns(unix_ns) if by_arrival else (self._now_ns(), 0)
                room = capacity - len(queue)
                for key, payload, arrived in got[:room]:
                    if arrived is None or not by_arrival:
                        queue.append((key, payload, t_ns))
                        self.intake_stamped += 1
                    else:
                        queue.append((key, payload, t_ns - max(0, now_unix_ns - arrived)))
                        self.arrival_stamped += 1
                for key, *_ in got[max(room, 0):]:
                    self._topic(key).dropped += 1
        except BaseException as exc:
            log.exception("recorder intake thread failed")
            self._error = exc

    def _clock_and_unix_ns(self, unix_ns) -> tuple[int, int]:
        """The recorder's clock and Unix time at one instant [ns]: of up to ``PAIR_TRIES`` reads
        clock, Unix time, clock, the narrowest (the first under ``PAIR_WIDTH_NS``), the clock at
        its middle. A thread paused between two plain reads (the GIL handed to the writer, a
        real-time loop taking the CPU) would date a whole batch's arrivals that much early."""
        best = None
        for _ in range(PAIR_TRIES):
            a, u, b = self._now_ns(), unix_ns(), self._now_ns()
            if best is None or b - a < best[0]:
                best = (b - a, (a + b) // 2, u)
            if b - a < PAIR_WIDTH_NS:
                break
        return best[1], best[2]

    def _topic(self, key: str) -> _Topic:
        with self._lock:
            topic = self._topics.get(key)
            if topic is None:
                topic = self._topics[key] = _Topic(self._types.get(key), self._gap_ns(key))
            return topic

    # -- writer thread -----------------------------------------------------------------
    def _run(self) -> None:
        """Every ``POLL_S``: write the queue (``BATCH`` at a time), a chunk per ``flush_period_s``."""
        period_s = self.config.flush_period_s
        next_flush, more = time.monotonic() + period_s, True
        try:
            while True:
                stopping = self._stop.wait(max(0.0, min(POLL_S, next_flush - time.monotonic())))
                while more:
                    more = self._drain(BATCH) == BATCH or (stopping and bool(self._queue))
                    if time.monotonic() >= next_flush:
                        self._writer.flush(self.config.fsync)
                        next_flush = time.monotonic() + period_s
                if stopping:
                    break
                more = True
        except BaseException as exc:  # a dead writer must be reported by close(), not vanish
            log.exception("recorder writer thread failed")
            self._error = exc

    def _reject(self, key: str, topic: _Topic, why: str) -> None:
        topic.rejected += 1
        self._warned[(key, why[:40])] += 1
        if self._warned[(key, why[:40])] <= 3:
            log.warning("recorder: rejected a message on %s: %s", key, why)

    def _drain(self, limit: int) -> int:
        """Write up to ``limit`` queued messages; returns how many were taken."""
        popleft, topics_get, writer = self._queue.popleft, self._topics.get, self._writer
        validate, n = self.config.validate, 0
        while n < limit:
            try:
                key, payload, t_ns = popleft()
            except IndexError:
                break
            n += 1
            topic = topics_get(key) or self._topic(key)
            topic.seen += 1
            if topic.msg_type is None:
                self._reject(key, topic, "unknown topic (not in teleop.bus.topics.TOPICS nor "
                                         "RecorderConfig.extra_topics)")
                continue
            if validate:
                try:
                    topic.layout = check_payload(topic.msg_type, payload, topic.layout)
                except Exception as exc:  # CodecError, or anything the deserialiser raises
                    self._reject(key, topic, f"malformed {topic.msg_type} payload ({exc})")
                    continue
            if not topic.registered:
                self._register(key, topic)
            stamp_ns = header_stamp_ns(payload) if topic.has_header else None
            writer.write(key, payload, t_ns, t_ns if stamp_ns is None else stamp_ns)
            last = topic.last_ns
            if last is not None and t_ns - last > topic.gap_ns:
                self.gaps.setdefault(key, []).append([last, t_ns])  # e.g. a node killed and restarted
            topic.last_ns = t_ns
            topic.written += 1
        return n

    def _register(self, key: str, topic: _Topic) -> None:
        msgdef = codec.msgdef_text(topic.msg_type)
        topic.has_header = has_header(msgdef)
        spec = self._specs.get(key)
        meta = {"msg_type": topic.msg_type}
        if spec is not None:
            meta.update(rate_hz=str(spec.rate_hz), description=str(spec.description))
        self._writer.channel_id(key, topic.msg_type, msgdef, meta)
        topic.registered = True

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
        for key, topic in list(self._topics.items()):
            if topic.last_ns is not None and now_ns - topic.last_ns > topic.gap_ns:
                out.setdefault(key, []).append([topic.last_ns, now_ns])
        return out

    # -- lifecycle ------------------------------------------------------------------------
    def stats(self) -> dict[str, TopicCounts]:
        """The per-topic counters: a snapshot while recording (messages still queued are not
        counted yet), exact once closed."""
        with self._lock:
            return {k: t.counts() for k, t in sorted(self._topics.items())}

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer (disk full, ...) or intake thread, else None."""
        return self._error

    def pending(self) -> int:
        """Messages queued but not yet written."""
        return len(self._queue)

    def close(self) -> dict[str, TopicCounts]:
        """Stop receiving, write everything queued, store the counters, finish the file."""
        if self._closed:
            return self.stats()
        self._closed, self._accepting = True, False
        try:
            self._subscription.close()  # on Zenoh: the intake takes what waits in the channel, then ends
        except Exception:  # the bus may already be closed
            log.debug("recorder: unsubscribe failed", exc_info=True)
        if hasattr(self, "_intake"):
            self._intake.join()
        self._stop.set()
        self._thread.join()
        stats = self.stats()
        try:
            if self._error is None:
                stop_ns = self._now_ns()
                log_times = {"arrival": self.arrival_stamped, "intake": self.intake_stamped}
                self._writer.add_metadata(RECORDER_STATS_METADATA, {
                    "stop_log_time_ns": stop_ns, **({"log_times": log_times} if hasattr(self, "_intake") else {}),
                    **{k: vars(v) for k, v in stats.items()}})
                self._writer.add_metadata(GAPS_METADATA, self.open_gaps(stop_ns))
        finally:
            self._writer.close()
        if self._error is not None:
            raise RecordingError(f"{self.path}: the recorder's writer failed: {self._error}") from self._error
        if self.intake_stamped and getattr(self._subscription, "stamps_arrivals", False):
            log.info("recorder: %d messages came stamped by their sender's Zenoh session: their log times are "
                     "the intake's, not their arrival's", self.intake_stamped)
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
