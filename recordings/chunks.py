"""Messages of an MCAP in log-time order, one chunk at a time, without per-record objects.

The ``mcap`` package's seeking reader builds a dataclass per record and merges the messages
of all chunks in a heap (a Python comparison per message). A recording whose chunks do not
overlap in log time (a recorder writes what it receives, in order) is in log-time order
chunk after chunk: ``ordered_chunks`` returns its matching chunk indexes in that order (None
when two overlap: the caller then uses the heap), and ``chunk_messages`` decompresses one
chunk (CRC checked), walks its records in one compiled pass (``_walk_records``: ~10 µs for a
chunk of ~570 messages, against ~0.8 ms for a ``struct`` loop) and gives the wanted messages
sorted by log time within the chunk (stable: ties keep file order, as the heap does), each
one's bytes cut only when it is taken: a player reading ahead between its puts then never
spends more than the decompression and CRC (~0.2 ms) in one call.

Chunk record (MCAP spec): start u64, end u64, uncompressed size u64, uncompressed CRC u32,
compression (u32 length + text), records (u64 length + bytes); inside, each record is opcode
u8, length u64, content; a Message is channel id u16, sequence u32, log time u64, publish
time u64, data.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator

import lz4.frame
import numba
import numpy as np
import zstandard

OP_MESSAGE = 0x05
_CHUNK_HEAD = struct.Struct("<QQQII")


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


_BYTES = numba.types.Array(numba.uint8, 1, "C", readonly=True)  # np.frombuffer of bytes
_WANTED = numba.types.Array(numba.boolean, 1, "C")
_OUT = numba.types.Array(numba.uint64, 2, "C")
#: Columns of ``_walk_records``'s output: the message content's start and end in the chunk, then
#: its fixed head (channel id u16, sequence u32, log time u64, publish time u64).
START, END, CID, SEQ, LOG, PUB = range(6)
_MESSAGE_HEAD_BYTES, _RECORD_HEAD_BYTES = 22, 9


@numba.njit(numba.int64(_BYTES, _WANTED, numba.uint64, numba.boolean, numba.uint64, _OUT), cache=True)
def _walk_records(data, wanted, lo, bounded, hi, out):
    """Walk the records of a decompressed chunk; row ``i`` of ``out`` gets the ``i``-th Message
    record (opcode 0x05) with ``wanted[channel id]`` and ``lo <= log time`` (``< hi`` when
    ``bounded``), in the columns above. Returns the rows filled, or -1 when a record runs past
    the chunk's end or a Message is shorter than its fixed head."""
    pos, n, count = 0, data.size, 0
    while pos < n:
        if pos + _RECORD_HEAD_BYTES > n:
            return -1
        length = np.uint64(0)
        for b in range(8):
            length |= np.uint64(data[pos + 1 + b]) << np.uint64(8 * b)
        body = pos + _RECORD_HEAD_BYTES
        if length > np.uint64(n - body):
            return -1
        end = body + np.int64(length)
        if data[pos] == 0x05:
            if length < _MESSAGE_HEAD_BYTES:
                return -1
            cid = np.uint64(data[body]) | (np.uint64(data[body + 1]) << np.uint64(8))
            log = np.uint64(0)
            for b in range(8):
                log |= np.uint64(data[body + 6 + b]) << np.uint64(8 * b)
            if wanted[cid] and log >= lo and (not bounded or log < hi):
                seq, pub = np.uint64(0), np.uint64(0)
                for b in range(4):
                    seq |= np.uint64(data[body + 2 + b]) << np.uint64(8 * b)
                for b in range(8):
                    pub |= np.uint64(data[body + 14 + b]) << np.uint64(8 * b)
                out[count, START], out[count, END], out[count, CID] = body + _MESSAGE_HEAD_BYTES, end, cid
                out[count, SEQ], out[count, LOG], out[count, PUB] = seq, log, pub
                count += 1
        pos = end
    return count


def chunk_messages(stream, index, channel_ids: set[int], start_ns: int | None, end_ns: int | None,
                   validate_crc: bool = True) -> Iterator[tuple[int, int, int, int, bytes]]:
    """``(log_time, publish_time, channel_id, sequence, data)`` of the wanted messages of the
    chunk at ``index`` (a ``ChunkIndex``), sorted by log time (module docstring). The chunk is
    read, checked and walked here (a ``ChunkError`` is raised by the call); the messages are
    cut from it as the returned iterator is advanced."""
    stream.seek(index.chunk_start_offset)
    raw = stream.read(index.chunk_length)
    if len(raw) != index.chunk_length:
        raise ChunkError(f"chunk at {index.chunk_start_offset}: truncated")
    off = _RECORD_HEAD_BYTES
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
    wanted = np.zeros(1 << 16, dtype=np.bool_)
    wanted[[c for c in channel_ids if 0 <= c < 1 << 16]] = True
    out = np.empty((len(data) // (_RECORD_HEAD_BYTES + _MESSAGE_HEAD_BYTES) + 1, 6), dtype=np.uint64)
    lo = 0 if start_ns is None else min(max(start_ns, 0), (1 << 64) - 1)
    bounded = end_ns is not None
    hi = min(max(end_ns, 0), (1 << 64) - 1) if bounded else 0
    if bounded and end_ns > (1 << 64) - 1:
        bounded = False  # every u64 log time is below it
    count = _walk_records(np.frombuffer(data, dtype=np.uint8), wanted, lo, bounded, hi, out)
    if count < 0:
        raise ChunkError(f"chunk at {index.chunk_start_offset}: a record runs past the chunk's end")
    out = out[:count]
    log = out[:, LOG]
    if count > 1 and np.any(log[1:] < log[:-1]):
        out = out[np.argsort(log, kind="stable")]
    return _cut(data, out)


def _cut(data: bytes, rows: np.ndarray) -> Iterator[tuple[int, int, int, int, bytes]]:
    """The messages of ``rows`` (``_walk_records``'s columns), their bytes cut one by one."""
    view = memoryview(data)
    for start, end, cid, seq, log, pub in rows.tolist():
        yield log, pub, cid, seq, bytes(view[start:end])
