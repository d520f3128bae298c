"""Recover a damaged MCAP (a recorder killed mid-file, a truncated copy) into a valid one.

The damaged file is read record by record from the start; every complete record is kept
(schemas, channels, metadata, attachments, and each chunk whose bytes are all there and
whose CRC matches). Reading stops at the first incomplete or corrupt record. A new file is
written with the same schemas, channels, messages (bytes and times unchanged), metadata and
attachments, plus the summary and an ``exograsp.repair`` record saying what was lost. The
input is never modified; an existing output is refused unless ``force``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from recordings.errors import RecordingError
from recordings.mcap_writer import ensure_new_output, metadata_strings
from recordings.reader import PROFILE, check_magic

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RepairReport:
    """What ``repair`` kept and what it could not read."""

    source: Path
    output: Path
    messages: int
    chunks: int
    chunks_lost: int
    metadata: int
    attachments: int
    had_summary: bool
    stop_reason: str
    bytes_read: int
    bytes_total: int

    def summary_line(self) -> str:
        lost = self.bytes_total - self.bytes_read
        return (
            f"{self.output}: recovered {self.messages} messages in {self.chunks} chunks, {self.metadata} metadata "
            f"records, {self.attachments} attachments from {self.source}; lost {self.chunks_lost} chunk(s), "
            f"{lost} trailing bytes ({self.stop_reason})"
        )


def default_output(path: Path) -> Path:
    return path.with_name(path.stem + ".repaired.mcap")


def repair(path: str | Path, out: str | Path | None = None, *, force: bool = False) -> RepairReport:
    """Write the readable part of ``path`` into ``out`` (default ``<stem>.repaired.mcap``)."""
    src = Path(path)
    check_magic(src)
    dst = Path(out) if out is not None else default_output(src)
    if dst.resolve() == src.resolve():
        raise RecordingError(f"{src}: repair never overwrites its input; choose another --out")
    ensure_new_output(dst, force)
    total = src.stat().st_size

    header, schemas, channels, items = None, {}, {}, []  # items: ("msg"|"meta"|"att", record)
    chunks = chunks_lost = 0
    reason, had_summary, offset = "read to the end", False, 0
    with open(src, "rb") as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # EndOfFile, struct.error, InvalidMagic, ...
                reason = f"stopped at byte {offset}: {type(exc).__name__} {exc}".strip()
                break
            offset = f.tell()
            if isinstance(record, Header):
                header = record
            elif isinstance(record, Schema):
                schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                channels.setdefault(record.id, record)
            elif isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:
                    chunks_lost += 1
                    log.warning("repair: %s: dropped a corrupt chunk (%s)", src, exc)
                    continue
                chunks += 1
                for r in inner:
                    if isinstance(r, Schema):
                        schemas.setdefault(r.id, r)
                    elif isinstance(r, Channel):
                        channels.setdefault(r.id, r)
                    elif isinstance(r, Message):
                        items.append(("msg", r))
            elif isinstance(record, Message):
                items.append(("msg", record))
            elif isinstance(record, Metadata):
                items.append(("meta", record))
            elif isinstance(record, Attachment):
                items.append(("att", record))
            elif isinstance(record, (DataEnd, Footer)):
                had_summary = True  # the data section ended cleanly: summary records follow
    if header is None:
        raise RecordingError(f"{src}: no MCAP header record could be read ({reason}); nothing to recover")

    dst_file = open(dst, "wb")
    try:
        writer = Writer(dst_file, compression=CompressionType.ZSTD)
        # exograsp writes the ros2 profile; a damaged header byte must not make the copy foreign
        writer.start(profile=PROFILE, library=header.library)
        schema_ids, channel_ids = {}, {}

        def channel_for(cid: int) -> int | None:
            if cid not in channel_ids:
                ch = channels.get(cid)
                if ch is None:
                    return None
                sid = 0
                if ch.schema_id:
                    if ch.schema_id not in schemas:
                        return None
                    if ch.schema_id not in schema_ids:
                        s = schemas[ch.schema_id]
                        schema_ids[ch.schema_id] = writer.register_schema(s.name, s.encoding, s.data)
                    sid = schema_ids[ch.schema_id]
                channel_ids[cid] = writer.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
            return channel_ids[cid]

        n_msg = n_meta = n_att = orphans = 0
        for kind, r in items:
            if kind == "msg":
                cid = channel_for(r.channel_id)
                if cid is None:
                    orphans += 1
                    continue
                writer.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
                n_msg += 1
            elif kind == "meta":
                writer.add_metadata(r.name, dict(r.metadata))
                n_meta += 1
            else:
                writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
                n_att += 1
        report = RepairReport(src, dst, n_msg, chunks, chunks_lost, n_meta, n_att, had_summary, reason, offset, total)
        writer.add_metadata(
            "exograsp.repair",
            metadata_strings(
                {
                    "source": str(src),
                    "messages_recovered": n_msg,
                    "messages_without_channel": orphans,
                    "chunks_recovered": chunks,
                    "chunks_lost": chunks_lost,
                    "bytes_read": offset,
                    "bytes_total": total,
                    "stop_reason": reason,
                }
            ),
        )
        writer.finish()
    except BaseException:
        dst_file.close()
        dst.unlink(missing_ok=True)
        raise
    dst_file.close()
    log.info("%s", report.summary_line())
    return report
