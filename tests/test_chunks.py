"""The fast chunk reader (``recordings.chunks``) gives what the mcap reader gives, a file
whose chunks overlap in time is still read in log-time order (the heap path), and the
compiled record walk agrees with a ``struct`` walk on random and damaged chunks."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from recordings import chunks
from recordings.chunks import ordered_chunks
from recordings.mcap_writer import SessionWriter
from recordings.reader import Recording
from teleop.bus import codec
from teleop.bus import topics as T

MSGDEF = "string data\n"


def write(path, times_ns):
    with SessionWriter(path, chunk_size_bytes=200) as w:  # a few messages per chunk
        w.add_metadata("exograsp.session", {"id": "chunks"})
        w.channel_id(T.STATUS, "std_msgs/msg/String", MSGDEF)
        w.channel_id(T.EVENTS, "std_msgs/msg/String", MSGDEF)
        for i, t in enumerate(times_ns):
            topic = T.STATUS if i % 3 else T.EVENTS
            w.write(topic, codec.encode(codec.STRING, codec.string_msg(f"m{i}")), t, t + 7, sequence=i)


def mcap_order(path, topics=None, start=None, end=None):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.publish_time, bytes(m.data))
                for _, c, m in make_reader(f).iter_messages(topics=topics, starting_at=start, ending_before=end)]


def ours(path, topics=None, start=None, end=None):
    with Recording(path) as rec:
        return [(r.topic, r.log_time_ns, r.publish_time_ns, r.data) for r in rec.raw_messages(topics, start, end)]


def test_in_order_file_reads_like_the_mcap_reader(tmp_path):
    path = tmp_path / "a.mcap"
    write(path, [1_000 * i for i in range(300)])
    with Recording(path) as rec:
        assert len(rec.summary.chunk_indexes) > 20
        ids = set(rec.summary.channels)
        assert ordered_chunks(rec.summary, ids, None, None) is not None
    assert ours(path) == mcap_order(path) and len(ours(path)) == 300
    assert ours(path, [T.EVENTS], 50_000, 200_000) == mcap_order(path, [T.EVENTS], 50_000, 200_000) != []


def test_overlapping_chunks_are_read_in_log_time_order(tmp_path):
    path = tmp_path / "b.mcap"
    times = [1_000 * ((i * 37) % 300) for i in range(300)]  # shuffled: chunks overlap
    write(path, times)
    with Recording(path) as rec:
        assert ordered_chunks(rec.summary, set(rec.summary.channels), None, None) is None
    got = ours(path)
    assert [t for _, t, _, _ in got] == sorted(times) and got == mcap_order(path)


def test_within_a_chunk_disorder_and_ties_read_like_the_mcap_reader(tmp_path):
    """One big chunk, log times out of order with ties: sorted stably, sequences and publish
    times kept, a channel and time window selected (the compiled walk against mcap's reader)."""
    path = tmp_path / "c.mcap"
    times = [1_000 * ((i * 7) % 50) for i in range(400)]  # each time eight times, out of order
    with SessionWriter(path, chunk_size_bytes=1 << 20) as w:
        w.add_metadata("exograsp.session", {"id": "chunks"})
        w.channel_id(T.STATUS, "std_msgs/msg/String", MSGDEF)
        w.channel_id(T.EVENTS, "std_msgs/msg/String", MSGDEF)
        for i, t in enumerate(times):
            w.write(T.STATUS if i % 3 else T.EVENTS, codec.encode(codec.STRING, codec.string_msg(f"m{i}" * (i % 5))),
                    t, t + i, sequence=i)
    with open(path, "rb") as f:
        expected = [(c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                    for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    with Recording(path) as rec:
        (index,) = rec.summary.chunk_indexes
        ids = {cid: ch.topic for cid, ch in rec.summary.channels.items()}
        got = [(ids[cid], log, pub, seq, data) for log, pub, cid, seq, data in rec.chunk_messages(index, set(ids))]
        assert got == expected and len(got) == 400
        events = {cid for cid, topic in ids.items() if topic == T.EVENTS}
        window = [(ids[c], lg, pb, sq, d) for lg, pb, c, sq, d in rec.chunk_messages(index, events, 10_000, 20_000)]
    assert window == [m for m in expected if m[0] == T.EVENTS and 10_000 <= m[1] < 20_000] != []


def python_walk(data: bytes, wanted: set[int], lo: int, hi: int | None):
    """Message records of a decompressed chunk, walked with ``struct`` (the MCAP spec's record
    framing), or None for a malformed chunk: the reference for ``_walk_records``."""
    out, pos = [], 0
    while pos < len(data):
        if pos + 9 > len(data):
            return None
        op, length = struct.unpack_from("<BQ", data, pos)
        body = pos + 9
        if length > len(data) - body:
            return None
        if op == 0x05:
            if length < 22:
                return None
            cid, seq, log, pub = struct.unpack_from("<HIQQ", data, body)
            if cid in wanted and lo <= log and (hi is None or log < hi):
                out.append((body + 22, body + length, cid, seq, log, pub))
        pos = body + length
    return out


def test_compiled_record_walk_matches_a_struct_walk_on_random_and_damaged_chunks():
    rng = np.random.default_rng(7)
    malformed = 0
    for trial in range(400):
        parts = []
        for _ in range(int(rng.integers(0, 30))):
            if rng.random() < 0.7:
                head = struct.pack("<HIQQ", int(rng.integers(0, 5)), int(rng.integers(0, 2**32)),
                                   int(rng.integers(0, 2**63)) * 2 + int(rng.integers(0, 2)), int(rng.integers(0, 2**63)))
                body = head + rng.bytes(int(rng.integers(0, 40)))
                parts.append(struct.pack("<BQ", 0x05, len(body)) + body)
            else:  # a Schema/Channel-like record that is not a message
                body = rng.bytes(int(rng.integers(0, 40)))
                parts.append(struct.pack("<BQ", int(rng.choice([0x03, 0x04, 0x06])), len(body)) + body)
        data = b"".join(parts)
        if trial % 4 == 3 and data:  # damage: cut it short, or make a length lie
            data = data[:int(rng.integers(0, len(data)))] if trial % 8 == 3 else data[:1] + b"\xff" * 8 + data[9:]
        if trial % 16 == 5:  # a message record shorter than the fixed head
            data += struct.pack("<BQ", 0x05, 10) + b"\0" * 10
        wanted = {int(c) for c in rng.choice(5, size=int(rng.integers(0, 6)), replace=True)}
        lo = int(rng.integers(0, 2**63)) if trial % 3 == 0 else 0
        hi = lo + int(rng.integers(0, 2**63)) if trial % 5 == 0 else None
        expected = python_walk(data, wanted, lo, hi)
        mask = np.zeros(1 << 16, dtype=np.bool_)
        mask[list(wanted)] = True
        out = np.empty((len(data) // 31 + 1, 6), dtype=np.uint64)
        count = chunks._walk_records(np.frombuffer(data, dtype=np.uint8), mask, lo, hi is not None, hi or 0, out)
        if expected is None:
            malformed += 1
            assert count == -1, trial
        else:
            assert [tuple(r) for r in out[:count].tolist()] == expected, trial
    assert malformed > 50


def test_a_record_running_past_the_chunk_is_a_chunk_error_raised_by_the_call(tmp_path):
    """A damaged record is found before any message is taken (the reader reports the chunk)."""
    path = tmp_path / "d.mcap"
    with SessionWriter(path, chunk_size_bytes=1 << 20, compression="none") as w:
        w.add_metadata("exograsp.session", {"id": "chunks"})
        w.channel_id(T.STATUS, "std_msgs/msg/String", MSGDEF)
        for i in range(20):
            w.write(T.STATUS, codec.encode(codec.STRING, codec.string_msg(f"m{i}")), i, i, sequence=i)
    with Recording(path) as rec:
        (index,) = rec.summary.chunk_indexes
        ids = set(rec.summary.channels)
        assert len(list(rec.chunk_messages(index, ids))) == 20
    raw = bytearray(path.read_bytes())
    last = raw.rfind(codec.encode(codec.STRING, codec.string_msg("m19")), index.chunk_start_offset,
                     index.chunk_start_offset + index.chunk_length)
    record_length_at = last - 22 - 8
    assert struct.unpack_from("<Q", raw, record_length_at)[0] == 22 + len(codec.encode(codec.STRING, codec.string_msg("m19")))
    struct.pack_into("<Q", raw, record_length_at, 10_000)  # runs past the chunk's end
    struct.pack_into("<I", raw, index.chunk_start_offset + 9 + 24, 0)  # CRC 0: not checked, the walk must find it
    path.write_bytes(bytes(raw))
    with Recording(path) as rec, pytest.raises(chunks.ChunkError, match="runs past"):
        rec.chunk_messages(index, ids)
