"""Derived recordings: ``recordings filter|merge|split`` write new, complete MCAP files.

Each output is a ``ros2``-profile MCAP (chunked, zstd, with summary and indexes) holding:
the schemas and channels (topic, encodings, channel metadata) of the messages it keeps;
every kept message with its bytes, log time, publish time and sequence unchanged, in log-time
order (ties: input order, then file order); every Metadata record and attachment of its
source(s), unchanged and in order (merge: of every input in turn, an attachment identical to
one already written (name, media type, bytes) once); and one ``exograsp.derived`` record
naming the operation, the sources and the selection. Windows are ``[start_ns, end_ns)`` of
log time, given as in replay (seconds from the first message or ``eN``: episode N).

- ``filter``: the messages of ``topics`` (all when None) inside the window.
- ``merge``: every message of several recordings interleaved by log time; a topic must carry
  the same schema (name, encoding, text) in every input.
- ``split``: one file per episode (``<stem>.e<N>.mcap``, discarded ones left out unless
  asked) or per ``every_s`` seconds (``<stem>.p<K>.mcap``).

The edits sidecar of a source (labels, trims set later) is not carried over: its episode
indexes name the source's episodes; the events on the bus topic are what the output has.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
from pathlib import Path
from typing import Sequence

from mcap.writer import CompressionType, Writer

from recordings.chunks import ordered_chunks
from recordings.errors import RecordingError
from recordings.mcap_writer import PROFILE, ensure_new_output
from recordings.reader import Recording
from recordings.replay import resolve_time

DERIVED_METADATA = "exograsp.derived"
CHUNK_SIZE_BYTES = 256 * 1024


class _Output:
    """One derived file: registers schemas/channels as first met, copies messages."""

    def __init__(self, path: Path, force: bool) -> None:
        self.path = ensure_new_output(Path(path), force)
        self._file = open(self.path, "wb")
        self.writer = Writer(self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="exograsp recordings")
        self._schemas: dict[tuple, int] = {}
        self._channels: dict[str, tuple[int, tuple]] = {}
        self._attachments: set[tuple] = set()
        self.messages = 0

    def channel(self, schema, channel) -> int:
        """The output channel id of ``channel`` (same topic, encodings, metadata, schema)."""
        skey = (schema.name, schema.encoding, bytes(schema.data)) if schema is not None else None
        known = self._channels.get(channel.topic)
        if known is not None:
            if known[1] != skey:
                raise RecordingError(f"topic {channel.topic}: a different schema in another input "
                                     f"({skey[0] if skey else None} vs {known[1][0] if known[1] else None})")
            return known[0]
        sid = 0
        if skey is not None:
            if skey not in self._schemas:
                self._schemas[skey] = self.writer.register_schema(name=skey[0], encoding=skey[1], data=skey[2])
            sid = self._schemas[skey]
        cid = self.writer.register_channel(topic=channel.topic, message_encoding=channel.message_encoding,
                                           schema_id=sid, metadata=dict(channel.metadata))
        self._channels[channel.topic] = (cid, skey)
        return cid

    def message(self, channel_id: int, log_time: int, publish_time: int, sequence: int, data: bytes) -> None:
        self.writer.add_message(channel_id=channel_id, log_time=log_time, data=data, publish_time=publish_time,
                                sequence=sequence)
        self.messages += 1

    def copy_records(self, reader) -> None:
        """Every Metadata record and attachment of ``reader`` (identical attachments once)."""
        for m in reader.iter_metadata():
            self.writer.add_metadata(m.name, dict(m.metadata))
        for a in reader.iter_attachments():
            key = (a.name, a.media_type, bytes(a.data))
            if key not in self._attachments:
                self._attachments.add(key)
                self.writer.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                                           media_type=a.media_type, data=a.data)

    def close(self, derived: dict) -> Path:
        self.writer.add_metadata(DERIVED_METADATA, {k: json.dumps(v) for k, v in derived.items()})
        self.writer.finish()
        self._file.close()
        return self.path

    def abort(self) -> None:
        self._file.close()
        self.path.unlink(missing_ok=True)


def _window(rec: Recording, start, end) -> tuple[int | None, int | None]:
    start_ns, end_ns = resolve_time(rec, start, end=False), resolve_time(rec, end, end=True)
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise RecordingError(f"the end must come after the start (got {start} .. {end})")
    return start_ns, end_ns


def _check_topics(rec: Recording, reader, topics: Sequence[str] | None) -> list[str] | None:
    if not topics:
        return None
    recorded = {ch.topic for ch in reader.get_summary().channels.values()}
    unknown = [t for t in topics if t not in recorded]
    if unknown:
        raise RecordingError(f"{rec.path}: topics not recorded: {', '.join(unknown)}; recorded: "
                             f"{', '.join(sorted(recorded))}")
    return list(topics)


def _write(out: Path, force: bool, sources: list[tuple[Recording, object]], topics, start_ns, end_ns,
           derived: dict) -> tuple[Path, int]:
    """Copy the selection of every ``(recording, raw reader)`` into ``out``; (path, messages)."""
    output = _Output(out, force)
    try:
        for _, reader in sources:
            output.copy_records(reader)
        out_ids = {}  # (input, its channel id) -> output channel id
        for k, (_, reader) in enumerate(sources):
            summary = reader.get_summary()
            for cid, ch in summary.channels.items():
                if topics is None or ch.topic in topics:
                    out_ids[(k, cid)] = output.channel(summary.schemas.get(ch.schema_id), ch)
        iterators = [_messages(k, rec, {c for j, c in out_ids if j == k}, start_ns, end_ns)
                     for k, (rec, _) in enumerate(sources)]
        for (log_time, k, _), (cid, pub_time, seq, data) in heapq.merge(*iterators, key=lambda item: item[0]):
            output.message(out_ids[(k, cid)], log_time, pub_time, seq, data)
        return output.close({**derived, "sources": [str(rec.path) for rec, _ in sources],
                             "topics": list(topics) if topics else None,
                             "start_ns": start_ns, "end_ns": end_ns}), output.messages
    except BaseException:
        output.abort()
        raise


def _messages(k: int, rec: Recording, channel_ids: set[int], start_ns, end_ns):
    """``((log_time, k, n), (channel id, publish time, sequence, data))`` of input ``k`` in log-time
    order: chunk by chunk (``recordings.chunks``) when its chunks do not overlap, else the mcap heap."""
    reader = rec.mcap_reader
    summary = reader.get_summary()
    order = ordered_chunks(summary, channel_ids, start_ns, end_ns)
    n = 0
    if order is None:
        topics = [summary.channels[c].topic for c in channel_ids]
        for _, channel, m in reader.iter_messages(topics=topics, starting_at=start_ns, ending_before=end_ns):
            yield (m.log_time, k, n), (m.channel_id, m.publish_time, m.sequence, m.data)
            n += 1
        return
    for index in order:
        for log_time, pub_time, cid, seq, data in rec.chunk_messages(index, channel_ids, start_ns, end_ns):
            yield (log_time, k, n), (cid, pub_time, seq, data)
            n += 1


def _open(path) -> tuple[Recording, object]:
    rec = Recording(path)  # the checks: an exograsp recording, not damaged or truncated
    return rec, rec.mcap_reader


def filter_recording(path, out, *, topics: Sequence[str] | None = None, start=None, end=None,
                     force: bool = False) -> tuple[Path, int]:
    """Write ``topics`` of ``path`` inside ``[start, end)`` to ``out``; (out, messages written)."""
    rec, reader = _open(path)
    with rec:
        if Path(out).resolve() == rec.path.resolve():
            raise RecordingError(f"{out}: the output must not be the input")
        start_ns, end_ns = _window(rec, start, end)
        return _write(out, force, [(rec, reader)], _check_topics(rec, reader, topics), start_ns, end_ns,
                      {"operation": "filter"})


def merge_recordings(paths: Sequence, out, *, force: bool = False) -> tuple[Path, int]:
    """Interleave every message of ``paths`` by log time into ``out``; (out, messages written)."""
    if len(paths) < 2:
        raise RecordingError("merge needs at least two recordings")
    opened = []
    try:
        for p in paths:
            opened.append(_open(p))
        if any(Path(out).resolve() == rec.path.resolve() for rec, _ in opened):
            raise RecordingError(f"{out}: the output must not be an input")
        return _write(out, force, opened, None, None, None, {"operation": "merge"})
    finally:
        for rec, _ in opened:
            rec.close()


def split_recording(path, out_dir, *, every_s: float | None = None, include_discarded: bool = False,
                    force: bool = False) -> list[tuple[Path, int]]:
    """One file per episode (``every_s`` None) or per ``every_s`` seconds in ``out_dir``;
    [(file, messages written)]."""
    rec, reader = _open(path)
    with rec:
        stem, out_dir = rec.path.stem, Path(out_dir)
        if every_s is None:
            episodes = [ep for ep in rec.episodes() if include_discarded or not ep.discarded]
            if not episodes:
                raise RecordingError(f"{rec.path}: no episodes to split by (use --every S)")
            parts = [(out_dir / f"{stem}.e{ep.index}.mcap", ep.start_ns,
                      (ep.stop_ns if ep.stop_ns is not None else rec.end_ns) + 1, {"episode": ep.index})
                     for ep in episodes]
        else:
            if not (every_s > 0 and math.isfinite(every_s)):
                raise RecordingError(f"--every must be a positive number of seconds, got {every_s}")
            step = int(round(every_s * 1e9))
            n = max(1, -(-(rec.end_ns + 1 - rec.start_ns) // step))
            parts = [(out_dir / f"{stem}.p{k}.mcap", rec.start_ns + k * step,
                      min(rec.start_ns + (k + 1) * step, rec.end_ns + 1), {"part": k, "every_s": every_s})
                     for k in range(n)]
        written = []
        for out, a, b, extra in parts:
            ensure_new_output(out, force)
        for out, a, b, extra in parts:
            written.append(_write(out, force, [(rec, reader)], None, a, b, {"operation": "split", **extra}))
        return written


def add_rewrite_parsers(sub, handler) -> None:
    """``recordings filter|merge|split`` on the ``recordings`` subparsers."""
    p = sub.add_parser("filter", help="write the chosen topics / time window of a recording to a new MCAP")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--out", type=Path, required=True, metavar="OUT.mcap")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="keep only these topics")
    p.add_argument("--start", default=None, metavar="S|eN", help="from S seconds after the first message, or episode N")
    p.add_argument("--end", default=None, metavar="S|eN", help="until S seconds, or episode N's stop")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=handler(_filter_cli))
    p = sub.add_parser("merge", help="interleave several recordings by log time into a new MCAP")
    p.add_argument("files", nargs="+", type=Path, metavar="FILE.mcap")
    p.add_argument("--out", type=Path, required=True, metavar="OUT.mcap")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=handler(_merge_cli))
    p = sub.add_parser("split", help="one new MCAP per episode (default) or per --every S seconds")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--out-dir", type=Path, required=True, metavar="DIR")
    p.add_argument("--every", type=float, default=None, metavar="S", help="split every S seconds instead")
    p.add_argument("--include-discarded", action="store_true", help="also write discarded episodes")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=handler(_split_cli))


def _filter_cli(args: argparse.Namespace) -> int:
    out, n = filter_recording(args.file, args.out, topics=args.topics, start=args.start, end=args.end,
                              force=args.force)
    print(f"wrote {out}: {n} messages")
    return 0


def _merge_cli(args: argparse.Namespace) -> int:
    out, n = merge_recordings(args.files, args.out, force=args.force)
    print(f"wrote {out}: {n} messages from {len(args.files)} recordings")
    return 0


def _split_cli(args: argparse.Namespace) -> int:
    for out, n in split_recording(args.file, args.out_dir, every_s=args.every,
                                  include_discarded=args.include_discarded, force=args.force):
        print(f"wrote {out}: {n} messages")
    return 0
