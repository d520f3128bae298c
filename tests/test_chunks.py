"""The fast chunk reader (``recordings.chunks``) gives what the mcap reader gives, and a file
whose chunks overlap in time is still read in log-time order (the heap path)."""

from __future__ import annotations

from mcap.reader import make_reader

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
