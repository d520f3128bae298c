"""``recordings filter|merge|split``: real new MCAP files that ``rerun mcap check`` accepts and
that read back with the selected messages (bytes, times, sequence, order), the schemas, the
metadata records and the attachments of their sources."""

from __future__ import annotations

import json
import subprocess

import pytest
from mcap.reader import make_reader

from recordings.errors import RecordingError
from recordings.reader import Recording
from recordings.rewrite import DERIVED_METADATA, filter_recording, merge_recordings, split_recording
from teleop.bus import topics as T
from tests.test_recorder import BIN, URDF, assert_rerun_check_ok, record_lockstep, rerun_cli

# three episodes: 0 kept (one stable mark), 1 discarded, 2 kept
SCRIPT = {20: "s", 60: "m", 100: "e", 200: "s", 260: "d", 300: "s", 500: "e"}


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    path = tmp_path_factory.mktemp("rewrite") / "src.mcap"
    record_lockstep(path, 3.0, SCRIPT)
    return path


def read_all(path):
    """(schemas by name, channels by topic, [(topic, log, publish, sequence, data)] in file log-time
    order, metadata records [(name, dict)], attachments [(name, media, bytes)])."""
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        schemas = {x.name: (x.encoding, bytes(x.data)) for x in s.schemas.values()}
        channels = {c.topic: (c.message_encoding, s.schemas[c.schema_id].name, dict(c.metadata))
                    for c in s.channels.values()}
        msgs = [(c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data)) for _, c, m in r.iter_messages()]
        meta = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        att = [(a.name, a.media_type, bytes(a.data)) for a in r.iter_attachments()]
    return schemas, channels, msgs, meta, att


def without_derived(meta):
    return [m for m in meta if m[0] != DERIVED_METADATA]


def test_filter_keeps_topics_window_schemas_metadata_and_attachments(source, tmp_path):
    out = tmp_path / "f.mcap"
    with Recording(source) as rec:
        t0 = rec.start_ns
    keep = [T.HAND_JOINT_STATES, T.EVENTS]
    path, n = filter_recording(source, out, topics=keep, start="0.5", end="2.0")
    assert path == out
    assert_rerun_check_ok(rerun_cli("mcap", "check", str(out)), keep)
    s_schemas, s_channels, s_msgs, s_meta, s_att = read_all(source)
    schemas, channels, msgs, meta, att = read_all(out)
    want = [m for m in s_msgs if m[0] in keep and t0 + 500_000_000 <= m[1] < t0 + 2_000_000_000]
    assert n == len(msgs) == len(want) > 300
    assert msgs == want  # bytes, log/publish times, sequence and order
    assert set(channels) == set(keep) and all(channels[t] == s_channels[t] for t in keep)
    assert schemas == {name: s_schemas[name] for _, name, _ in channels.values()}
    assert without_derived(meta) == s_meta and len(meta) == len(s_meta) + 1
    derived = {k: json.loads(v) for k, v in dict(meta)[DERIVED_METADATA].items()}
    assert derived["operation"] == "filter" and derived["topics"] == keep
    assert derived["start_ns"] == t0 + 500_000_000 and derived["end_ns"] == t0 + 2_000_000_000
    assert att == s_att and att[0][2].decode() == URDF
    with Recording(out) as rec:  # still an exograsp recording: the reader's checks pass
        assert rec.message_counts == {t: sum(1 for m in want if m[0] == t) for t in keep}


def test_filter_by_episode_keeps_that_episode(source, tmp_path):
    out = tmp_path / "e2.mcap"
    filter_recording(source, out, start="e2", end="e2")
    with Recording(source) as rec:
        ep = rec.episodes()[2]
    with Recording(out) as rec:
        eps = rec.episodes()
        assert len(eps) == 1 and (eps[0].start_ns, eps[0].stop_ns) == (ep.start_ns, ep.stop_ns)
        assert rec.start_ns >= ep.start_ns and rec.end_ns <= ep.stop_ns


def test_split_by_episode_and_merge_back(source, tmp_path):
    parts = split_recording(source, tmp_path / "parts")
    assert [p.name for p, _ in parts] == ["src.e0.mcap", "src.e2.mcap"]  # the discarded one left out
    s_schemas, _, s_msgs, s_meta, s_att = read_all(source)
    with Recording(source) as rec:
        eps = rec.episodes()
    for (path, n), ep in zip(parts, (eps[0], eps[2])):
        assert_rerun_check_ok(rerun_cli("mcap", "check", str(path)), [T.HAND_JOINT_STATES, T.EVENTS])
        _, _, msgs, meta, att = read_all(path)
        assert msgs == [m for m in s_msgs if ep.start_ns <= m[1] <= ep.stop_ns] and n == len(msgs)
        assert without_derived(meta) == s_meta and att == s_att
    all_parts = split_recording(source, tmp_path / "all", include_discarded=True)
    assert len(all_parts) == 3
    # split every second, then merge: the original messages exactly
    pieces = split_recording(source, tmp_path / "sec", every_s=1.0)
    assert len(pieces) == 3 and sum(n for _, n in pieces) == len(s_msgs)
    merged, n = merge_recordings([p for p, _ in reversed(pieces)], tmp_path / "merged.mcap")
    schemas, _, msgs, meta, att = read_all(merged)
    assert n == len(s_msgs) and msgs == s_msgs and schemas == s_schemas
    assert att == s_att  # identical attachments written once
    assert without_derived(meta) == s_meta * 3  # every piece's records, in input order
    assert_rerun_check_ok(rerun_cli("mcap", "check", str(merged)), [T.HAND_JOINT_STATES])


def test_merge_interleaves_two_sessions_by_log_time(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record_lockstep(a, 0.5)
    record_lockstep(b, 0.5, urdf="<robot name='other'/>")
    merged, n = merge_recordings([a, b], tmp_path / "ab.mcap")
    _, _, ma, _, att_a = read_all(a)
    _, _, mb, _, att_b = read_all(b)
    _, _, msgs, _, att = read_all(merged)
    assert n == len(ma) + len(mb) == len(msgs)
    assert sorted(msgs, key=lambda m: m[1]) == msgs  # log-time order
    assert [m for m in msgs if m in set(ma)] and sorted(msgs) == sorted(ma + mb)
    assert att == att_a + att_b  # different hand models: both kept


def test_errors_name_the_problem(source, tmp_path):
    with pytest.raises(RecordingError, match="topics not recorded: exograsp/nope"):
        filter_recording(source, tmp_path / "x.mcap", topics=["exograsp/nope"])
    with pytest.raises(RecordingError, match="must not be the input"):
        filter_recording(source, source, force=True)
    with pytest.raises(RecordingError, match="at least two"):
        merge_recordings([source], tmp_path / "y.mcap")
    with pytest.raises(RecordingError, match="positive"):
        split_recording(source, tmp_path / "z", every_s=0)
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.slow
def test_cli_filter_and_split(source, tmp_path):
    exo = [str(BIN / "exograsp"), "recordings"]
    out = tmp_path / "cli.mcap"
    proc = subprocess.run([*exo, "filter", str(source), "--out", str(out), "--topics", T.EVENTS],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    _, _, s_msgs, _, _ = read_all(source)
    n_events = sum(1 for m in s_msgs if m[0] == T.EVENTS)
    assert f"{n_events} messages" in proc.stdout and len(read_all(out)[2]) == n_events
    proc = subprocess.run([*exo, "split", str(source), "--out-dir", str(tmp_path / "s")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.count("wrote ") == 2, proc.stderr
