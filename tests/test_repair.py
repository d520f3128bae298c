"""Repair: truncated and corrupted recordings recovered into valid files; kill -9 of a live
recorder loses at most the last second."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.clock import WallClock
from recordings.errors import OutputExistsError, RecordingError
from recordings.reader import Recording
from recordings.recorder import RecorderConfig
from recordings.repair import repair
from recordings.traffic import SessionTraffic, run_traffic
from teleop.bus import codec, topics
from teleop.bus import BusConfig, ZenohBus
from tests.test_recorder import BIN, assert_rerun_check_ok, record_lockstep, rerun_cli, start_record_process


def all_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log_time_ns, bytes) of every message, in file order, read by rosbags."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def chunk_messages(path: Path, offset: int) -> list[tuple[str, int, bytes]]:
    """(topic, log_time_ns, bytes) of the messages in the chunk that starts at ``offset``."""
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    with open(path, "rb") as f:
        f.seek(offset)
        chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
    assert isinstance(chunk, Chunk)
    with open(path, "rb") as f:
        topics = {r.id: r.topic for r in StreamReader(f).records if isinstance(r, Channel)}
    return [(topics[r.channel_id], r.log_time, bytes(r.data)) for r in breakup_chunk(chunk) if isinstance(r, Message)]


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "s.mcap"
    # chunks close by size, not by the wall-clock flush period, so they do not depend on the load
    config = RecorderConfig(flush_period_s=600.0, chunk_size_bytes=64 * 1024)
    record_lockstep(path, 3.0, {20: "s", 200: "m", 400: "e"}, config=config)
    return path


@pytest.mark.parametrize("fraction", [0.35, 0.7, 0.999])
def test_truncated_file_is_refused_then_repaired_to_a_prefix(session, tmp_path, fraction):
    data = session.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    before = sha(cut)
    with pytest.raises(RecordingError, match="exograsp recordings repair"):
        Recording(cut)
    report = repair(cut)
    assert sha(cut) == before  # the input is never touched
    assert report.output == tmp_path / "cut.repaired.mcap"
    original = all_messages(session)
    recovered = all_messages(report.output)
    assert 0 < len(recovered) <= len(original)
    assert recovered == original[: len(recovered)]  # complete chunks only: an exact prefix
    assert report.messages == len(recovered)
    with Recording(report.output) as rec:
        assert rec.metadata_values("operator")["name"] == "ann"
        assert "hand.urdf" in rec.attachments()
        assert rec.metadata_values("exograsp.repair")["messages_recovered"] == len(recovered)
        assert_rerun_check_ok(rerun_cli("mcap", "check", str(report.output)), rec.channels)
    if fraction > 0.99:  # only the summary was cut: every message survives
        assert len(recovered) == len(original)


def test_a_corrupt_chunk_is_dropped_and_the_later_ones_kept(session, tmp_path):
    from mcap.reader import make_reader

    with open(session, "rb") as f:
        chunk_indexes = make_reader(f).get_summary().chunk_indexes
    assert len(chunk_indexes) >= 4
    victim = chunk_indexes[2]
    data = bytearray(session.read_bytes())
    middle = victim.chunk_start_offset + victim.chunk_length // 2
    data[middle : middle + 8] = bytes(b ^ 0xFF for b in data[middle : middle + 8])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    report = repair(bad, tmp_path / "fixed.mcap")
    assert report.chunks_lost == 1
    original = all_messages(session)
    lost = chunk_messages(session, victim.chunk_start_offset)
    assert len(lost) > 100
    recovered = all_messages(report.output)
    assert len(recovered) == len(original) - len(lost)
    assert set(recovered) == set(original) - set(lost)
    assert recovered[-1] == original[-1]  # chunks after the damage are kept


def test_repair_refuses_to_overwrite(session, tmp_path):
    with pytest.raises(RecordingError, match="never overwrites its input"):
        repair(session, session)
    out = tmp_path / "o.mcap"
    out.write_bytes(b"keep")
    with pytest.raises(OutputExistsError):
        repair(session, out)
    assert out.read_bytes() == b"keep"
    assert repair(session, out, force=True).messages == len(all_messages(session))


def test_non_mcap_input_is_a_clear_error(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"PK\x03\x04 this is a zip file")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        repair(junk)
    assert not (tmp_path / "junk.repaired.mcap").exists()


@pytest.mark.slow
def test_repair_cli(session, tmp_path):
    data = session.read_bytes()
    cut = tmp_path / "c.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "r.mcap"
    run = subprocess.run([str(BIN / "exograsp"), "recordings", "repair", str(cut), "--out", str(out)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "recovered" in run.stdout and out.exists()
    again = subprocess.run([str(BIN / "exograsp"), "recordings", "repair", str(cut), "--out", str(out)],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 1 and "--force" in again.stderr


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> tuple[bytes, set]:
    path = tmp_path_factory.mktemp("small") / "s.mcap"
    record_lockstep(path, 0.3, {5: "s", 30: "m"}, config=RecorderConfig(chunk_size_bytes=16 * 1024))
    return path.read_bytes(), set(all_messages(path))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(1, 255)), max_size=3))
def test_any_damage_gives_a_recording_error_or_a_valid_subset(small, tmp_path, cut, flips):
    data, original = small
    damaged = bytearray(data[: int(len(data) * cut)])
    for where, mask in flips:
        if damaged:
            damaged[int(where * (len(damaged) - 1))] ^= mask
    src = tmp_path / "d.mcap"
    src.write_bytes(bytes(damaged))
    out = tmp_path / "d.repaired.mcap"
    out.unlink(missing_ok=True)
    try:
        with Recording(src) as rec:  # reading a damaged file: data or a RecordingError, nothing else
            list(rec.raw_messages())
    except RecordingError:
        pass
    try:
        report = repair(src, out)
    except RecordingError:
        assert not out.exists()
        return
    assert set(all_messages(report.output)) <= original


class _LoggingBus:
    """Forwards puts to a bus and logs ``(key, payload, perf_counter time)`` of each."""

    def __init__(self, bus) -> None:
        self.bus, self.sent = bus, []

    def publisher(self, key: str):
        pub, sent = self.bus.publisher(key), self.sent

        class _Pub:
            def put(self, payload: bytes) -> None:
                pub.put(payload)
                sent.append((key, bytes(payload), time.perf_counter()))

        return _Pub()


@pytest.mark.slow
def test_kill_9_mid_recording_loses_at_most_the_last_second(tmp_path):
    """Session traffic plus a 200 Hz sequence of events (reliable, congestion *block*: the
    transport never drops them). Every event older than 1 s before the kill must be in the
    repaired file. The loop topics are best effort with congestion *drop*: under CPU load
    Zenoh itself may drop a few before they reach the recorder (a bare subscriber loses as
    many), so for them at most 1 % of the old messages may be missing."""
    proc, endpoint = start_record_process(tmp_path, "killed")
    try:
        with ZenohBus(BusConfig(connect=(endpoint,))) as zbus:
            bus = _LoggingBus(zbus)
            traffic = SessionTraffic(bus, WallClock())  # declares the publishers
            events = bus.publisher(topics.EVENTS)
            time.sleep(1.5)  # let the peers link and the declarations propagate before counting

            def probe(i: int) -> None:
                events.put(codec.encode(codec.STRING, codec.string_msg(json.dumps({"kind": "probe", "seq": i}))))

            run_traffic(traffic, 3.0, on_tick=probe)
            t_kill = time.perf_counter()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    damaged = tmp_path / "killed.mcap"
    with pytest.raises(RecordingError):
        Recording(damaged)
    report = repair(damaged)
    recorded = {(topic, data) for topic, _, data in all_messages(report.output)}
    old = [(k, p) for k, p, t in bus.sent if t < t_kill - 1.0]
    missing_old = [m for m in old if m not in recorded]
    last_second = [(k, p) for k, p, t in bus.sent if t >= t_kill - 1.0]
    lost_recent = sum(m not in recorded for m in last_second)
    print(f"kill -9: {len(bus.sent)} sent, {len(recorded)} recovered; lost {len(missing_old)} older than 1 s "
          f"{Counter(k for k, _ in missing_old)}, {lost_recent}/{len(last_second)} of the last second")
    old_events = [m for m in old if m[0] == topics.EVENTS]
    assert len(old_events) > 300 and len(old) > 3000
    assert [m for m in old_events if m not in recorded] == []
    assert len(missing_old) <= 0.01 * len(old)
    assert rerun_cli("mcap", "check", str(report.output)).returncode == 0
