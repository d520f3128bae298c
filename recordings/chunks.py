"""Messages of an MCAP in log-time order, one chunk at a time, without per-record objects.

The ``mcap`` package's seeking reader builds a dataclass per record and merges the messages
of all chunks in a heap (a Python comparison per message). A recording whose chunks do not
overlap in log time (a recorder writes what it receives, in order) is in log-time order
chunk after chunk: ``ordered_chunks`` returns its matching chunk indexes in that order (None
when two overlap: the caller then uses the heap), and ``chunk_messages`` decompresses one
chunk (CRC checked), walks its records with ``struct`` and returns the wanted messages sorted
by log time within the chunk (stable: ties keep file order, as the heap does).

Chunk record (MCAP spec): start u64, end u64, uncompressed size u64, uncompressed CRC u32,
compression (u32 length + text), records (u64 length + bytes); inside, each record is opcode
u8, length u64, content; a Message is channel id u16, sequence u32, log time u64, publish
time u64, data.
"""

from __future__ import annotations

import struct
import zlib

import lz4.frame
import zstandard

OP_MESSAGE = 0x05
_CHUNK_HEAD = struct.Struct("<QQQII")
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_HEAD = struct.Struct("<HIQQ")


class ChunkError(ValueError):
    """A chunk that does not decompress, fails its CRC or has a malformed record."""


def ordered_chunks(summary, channel_ids: set[int], start_ns: int | None, end_ns: int | None):
    """Chunk indexes holding ``channel_ids`` and overlapping ``[start_ns, end_ns)``, in file
    order, or None when their time ranges overlap (file order is then not log-time order)."""
    chunks = [c for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
              if channel_ids.intersection(c.message_index_offsets)
              and (start_ns is None or c.message_end_time >= start_ns)
              and (end_ns is None or c.message_start_time < end_ns)]
    for a, b in zip(chunks, chunks[1:]):
        if a.message_end_time > b.message_start_time:
            return None
    return chunks


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        return lz4.frame.decompress(data)
    raise ChunkError(f"unknown chunk compression {compression!r}")


def chunk_messages(stream, index, channel_ids: set[int], start_ns: int | None, end_ns: int | None,
                   validate_crc: bool = True) -> list[tuple[int, int, int, int, bytes]]:
    """``(log_time, publish_time, channel_id, sequence, data)`` of the wanted messages of the
    chunk at ``index`` (a ``ChunkIndex``), sorted by log time (module docstring)."""
    stream.seek(index.chunk_start_offset)
    raw = stream.read(index.chunk_length)
    if len(raw) != index.chunk_length:
        raise ChunkError(f"chunk at {index.chunk_start_offset}: truncated")
    off = 9  # opcode u8 + record length u64
    _, _, size, crc, clen = _CHUNK_HEAD.unpack_from(raw, off)
    off += _CHUNK_HEAD.size
    compression = raw[off:off + clen].decode()
    off += clen
    (rlen,) = struct.unpack_from("<Q", raw, off)
    off += 8
    try:
        data = _decompress(compression, raw[off:off + rlen], size)
    except ChunkError:
        raise
    except Exception as exc:
        raise ChunkError(f"chunk at {index.chunk_start_offset}: does not decompress: {exc}") from exc
    if len(data) != size or (validate_crc and crc != 0 and zlib.crc32(data) != crc):
        raise ChunkError(f"chunk at {index.chunk_start_offset}: CRC or size mismatch")
    out = []
    pos, n, view = 0, len(data), memoryview(data)
    lo = -1 if start_ns is None else start_ns
    hi = 1 << 64 if end_ns is None else end_ns
    while pos < n:
        op, length = _RECORD_HEAD.unpack_from(data, pos)
        pos += _RECORD_HEAD.size
        if pos + length > n:
            raise ChunkError(f"chunk at {index.chunk_start_offset}: a record runs past the chunk's end")
        if op == OP_MESSAGE:
            cid, seq, log_time, pub_time = _MESSAGE_HEAD.unpack_from(data, pos)
            if cid in channel_ids and lo <= log_time < hi:
                out.append((log_time, pub_time, cid, seq, bytes(view[pos + _MESSAGE_HEAD.size:pos + length])))
        pos += length
    if any(out[i][0] > out[i + 1][0] for i in range(len(out) - 1)):
        out.sort(key=lambda m: m[0])  # stable
    return out
