"""Recorder: bus traffic (LocalBus lockstep, ZenohBus real time) → MCAP that Rerun, rosbags
and our reader all read back exactly."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.clock import SimClock, WallClock
from recordings.errors import OutputExistsError, RecordingError
from recordings.keys import KeyEvents
from recordings.reader import Recording
from recordings.recorder import Recorder, RecorderConfig, header_stamp_ns
from recordings.traffic import SessionTraffic, joint_values, run_traffic
from teleop.bus import codec, topics
from teleop.bus import BusConfig, LocalBus, ZenohBus

BIN = Path(sys.executable).parent
URDF = "<robot name='tiny'><link name='base'/></robot>"
META = {"operator": {"name": "ann", "hand": "right"}, "object": {"name": "sphere", "radius_m": 0.035}}


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "rerun"), *args], capture_output=True, text=True, timeout=60)


def assert_rerun_check_ok(check: subprocess.CompletedProcess, topic_names) -> None:
    """``rerun mcap check`` exited 0 and reports every topic with status ``ok``."""
    assert check.returncode == 0, check.stdout + check.stderr
    lines = check.stdout.splitlines()
    for topic in topic_names:
        row = [line for line in lines if line.rstrip().split()[-2:-1] == [topic]]
        assert row and row[0].split()[0] == "ok", (topic, check.stdout)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_record_process(out_dir: Path, session_id: str, *extra: str) -> tuple[subprocess.Popen, str]:
    """``exograsp record`` listening on a free loopback port, once it says it is recording."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [str(BIN / "exograsp"), "record", "--out", str(out_dir), "--listen", endpoint, "--session-id", session_id,
         *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    line = proc.stdout.readline()
    if "recording to" not in line:
        proc.kill()
        raise AssertionError(f"exograsp record did not start: {line!r} {proc.stderr.read()}")
    return proc, endpoint


def record_lockstep(path: Path, duration_s: float = 2.0, key_script=None, label: str = "large_diameter",
                    urdf=URDF, metadata=META, config=None):
    """Record ``duration_s`` of session traffic in lockstep; returns (stats, traffic, keys, sent)
    where ``sent`` lists every ``(key, payload)`` put on the bus."""
    clock = SimClock()
    sent = []
    with LocalBus() as bus:
        recorder = Recorder(bus, path, metadata, clock, urdf=urdf, config=config)
        bus.subscribe("exograsp/**", lambda key, payload: sent.append((key, bytes(payload))))
        traffic = SessionTraffic(bus, clock)
        keys = KeyEvents(bus, clock, label=label)
        run_traffic(traffic, duration_s, keys, key_script)
        stats = recorder.close()
    return stats, traffic, keys, sent


def test_lockstep_recording_is_complete_and_readable_by_three_tools(tmp_path):
    path = tmp_path / "s.mcap"
    stats, traffic, keys, sent = record_lockstep(path, 2.0, {40: "s", 120: "m", 200: "e"})
    for key, n in traffic.published.items():
        assert (stats[key].received, stats[key].written, stats[key].dropped, stats[key].rejected) == (n, n, 0, 0)
    assert stats[topics.EVENTS].written == 3
    assert traffic.published[topics.HAND_JOINT_STATES] == 400  # 200 Hz for 2 s
    assert traffic.published[topics.PASSIVITY] == 200  # 100 Hz
    assert traffic.published[topics.HAND_COMMANDS] == 200  # 100 Hz

    check = rerun_cli("mcap", "check", str(path))
    assert check.returncode == 0, check.stdout + check.stderr
    assert_rerun_check_ok(check, stats)

    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {k: v.written for k, v in stats.items()}
        recorded = []
        phase = sum(map(ord, topics.HAND_JOINT_STATES)) % 7
        for conn, log_ns, raw in reader.messages():
            recorded.append((conn.topic, bytes(raw)))
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == topics.HAND_JOINT_STATES:
                t_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
                assert abs(log_ns * 1e-9 - t_s) < 2e-9  # lockstep: received at the instant it was stamped
                np.testing.assert_allclose(msg.position, joint_values(t_s, 20, phase), rtol=0, atol=1e-12)
        assert sorted(recorded) == sorted(sent)  # every payload, bytes unchanged

    with Recording(path) as rec:
        assert rec.metadata_values("operator") == {"name": "ann", "hand": "right"}
        assert rec.metadata_values("object")["radius_m"] == 0.035
        assert rec.attachments()["hand.urdf"].decode() == URDF
        for raw in rec.raw_messages([topics.HAND_CHANNEL_STATES]):
            assert raw.publish_time_ns == header_stamp_ns(raw.data) == raw.log_time_ns
        status = next(rec.raw_messages([topics.STATUS]))
        assert status.publish_time_ns == status.log_time_ns  # no header: publish time = receive time
        stats_meta = rec.metadata_values("exograsp.recorder_stats")
        assert stats_meta[topics.HAND_JOINT_STATES]["written"] == 400


def test_rerun_convert_decodes_joint_states_semantically(tmp_path):
    path = tmp_path / "s.mcap"
    record_lockstep(path, 0.5)
    out = tmp_path / "s.rrd"
    conv = rerun_cli("mcap", "convert", str(path), "-o", str(out))
    assert conv.returncode == 0, conv.stderr
    stats = rerun_cli("rrd", "stats", str(out))
    assert stats.returncode == 0, stats.stderr
    for topic in (topics.HAND_JOINT_STATES, topics.HAND_CHANNEL_STATES, topics.EXO_JOINT_STATES):
        assert f"/{topic}/position" in stats.stdout
        assert f"/{topic}/effort" in stats.stdout


def test_zenoh_recording_across_sessions_keeps_the_messages_in_order(tmp_path):
    """Events (reliable, congestion block) must all arrive; the channel states are best effort
    with congestion drop, so under CPU load Zenoh may drop a few before the recorder sees them:
    what arrives must be exact and in order."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "z.mcap"
    with ZenohBus(BusConfig(listen=(endpoint,))) as rbus, ZenohBus(BusConfig(connect=(endpoint,))) as pbus:
        recorder = Recorder(rbus, path, META, WallClock())
        pub = pbus.publisher(topics.HAND_CHANNEL_STATES)
        events = pbus.publisher(topics.EVENTS)
        names = topics.TOPICS[topics.HAND_CHANNEL_STATES].names
        deadline = time.monotonic() + 5.0
        while recorder.stats().get(topics.EVENTS) is None and time.monotonic() < deadline:
            events.put(codec.encode(codec.STRING, codec.string_msg(json.dumps({"kind": "probe", "i": -1}))))
            time.sleep(0.05)
        assert recorder.stats().get(topics.EVENTS), "the recorder never received the probe over Zenoh"
        n_probes = recorder.stats()[topics.EVENTS].received
        time.sleep(0.2)
        for i in range(300):
            pub.put(codec.encode(codec.JOINT_STATE, codec.joint_state(names, position=np.full(9, i * 1e-3),
                                                                         stamp_s=1.0 + i * 1e-3)))
            if i % 6 == 0:
                events.put(codec.encode(codec.STRING, codec.string_msg(json.dumps({"kind": "seq", "i": i // 6}))))
            time.sleep(0.001)
        deadline = time.monotonic() + 3.0
        while (recorder.stats().get(topics.HAND_CHANNEL_STATES) is None
               or recorder.stats()[topics.HAND_CHANNEL_STATES].received < 300) and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)
        stats = recorder.close()
    n = stats[topics.HAND_CHANNEL_STATES].written
    assert n >= 290 and stats[topics.HAND_CHANNEL_STATES].dropped == 0
    with Recording(path) as rec:
        assert [e["i"] for e in rec.events() if e["kind"] == "seq"] == list(range(50))
        series = rec.joint_states(topics.HAND_CHANNEL_STATES)
        raws = list(rec.raw_messages([topics.HAND_CHANNEL_STATES]))
    index = np.array([round((r.publish_time_ns - 1_000_000_000) / 1_000_000) for r in raws])
    assert np.all(np.diff(index) > 0) and index[0] >= 0 and index[-1] <= 299  # in order, no duplicates
    np.testing.assert_allclose(series.position[:, 0], index * 1e-3)  # each message is the one sent
    assert np.all(np.diff(series.log_time_ns) >= 0)
    assert n_probes >= 1
    assert rerun_cli("mcap", "check", str(path)).returncode == 0


def test_bad_and_unknown_messages_are_rejected_counted_and_the_file_stays_valid(tmp_path):
    path = tmp_path / "bad.mcap"
    clock = SimClock(1.0)
    with LocalBus() as bus:
        recorder = Recorder(bus, path, {}, clock)
        good = codec.encode(codec.JOINT_STATE, codec.joint_state(["a"], [1.0], stamp_s=1.0))
        bus.publisher(topics.HAND_COMMANDS).put(good)
        bus.publisher(topics.HAND_COMMANDS).put(good[:9])  # truncated CDR
        bus.publisher(topics.HAND_COMMANDS).put(b"not cdr at all")
        bus.publisher("exograsp/unknown/topic").put(good)
        stats = recorder.close()
    assert vars(stats[topics.HAND_COMMANDS]) == {"received": 3, "written": 1, "dropped": 0, "rejected": 2}
    assert vars(stats["exograsp/unknown/topic"]) == {"received": 1, "written": 0, "dropped": 0, "rejected": 1}
    assert rerun_cli("mcap", "check", str(path)).returncode == 0
    with Recording(path) as rec:
        assert rec.message_counts == {topics.HAND_COMMANDS: 1}


def test_extra_topics_are_recorded_with_their_type(tmp_path):
    path = tmp_path / "x.mcap"
    with LocalBus() as bus:
        rec = Recorder(bus, path, {}, SimClock(), config=RecorderConfig(extra_topics={"exograsp/tool/note": codec.STRING}))
        bus.publisher("exograsp/tool/note").put(codec.encode(codec.STRING, codec.string_msg("hi")))
        rec.close()
    with Recording(path) as r:
        assert r.channels == {"exograsp/tool/note": codec.STRING}
        assert [m.data for _, m in r.messages()] == ["hi"]


def test_counters_add_up_when_the_queue_overflows(tmp_path):
    path = tmp_path / "q.mcap"
    with LocalBus() as bus:
        rec = Recorder(bus, path, {}, SimClock(), config=RecorderConfig(queue_size=4))
        pub = bus.publisher(topics.HAND_JOINT_STATES)
        payload = codec.encode(codec.JOINT_STATE, codec.joint_state(["a"], [1.0]))
        for _ in range(3000):
            pub.put(payload)
        c = rec.close()[topics.HAND_JOINT_STATES]
    assert c.received == 3000 and c.written + c.dropped == 3000 and c.rejected == 0
    with Recording(path) as r:
        assert r.message_counts[topics.HAND_JOINT_STATES] == c.written


def test_existing_output_is_refused_unless_forced(tmp_path):
    path = tmp_path / "s.mcap"
    path.write_bytes(b"precious")
    with LocalBus() as bus:
        with pytest.raises(OutputExistsError, match="--force"):
            Recorder(bus, path, {}, SimClock())
        assert path.read_bytes() == b"precious"
        Recorder(bus, path, {}, SimClock(), force=True).close()
    with Recording(path) as r:
        assert r.message_counts == {}


def test_bad_metadata_or_urdf_is_refused_before_a_file_exists(tmp_path):
    with LocalBus() as bus:
        with pytest.raises(RecordingError, match="operator"):
            Recorder(bus, tmp_path / "m.mcap", {"operator": "ann"}, SimClock())
        with pytest.raises(RecordingError, match="cannot read the hand URDF"):
            Recorder(bus, tmp_path / "m.mcap", {}, SimClock(), urdf=tmp_path / "missing.urdf")
    assert not (tmp_path / "m.mcap").exists()


def test_header_stamp_is_read_from_both_cdr_byte_orders():
    le = b"\x00\x01\x00\x00" + struct.pack("<iI", 12, 345)
    be = b"\x00\x00\x00\x00" + struct.pack(">iI", 12, 345)
    assert header_stamp_ns(le) == header_stamp_ns(be) == 12_000_000_345
    assert header_stamp_ns(b"\x00\x01\x00\x00") is None
    assert header_stamp_ns(b"\x07\x07" + bytes(10)) is None
    msg = codec.joint_state(["a"], [0.0], stamp_s=3.25)
    assert header_stamp_ns(codec.encode(codec.JOINT_STATE, msg)) == 3_250_000_000


@pytest.mark.slow
def test_record_cli_stops_cleanly_on_sigterm_and_prints_counts(tmp_path):
    import signal

    meta = tmp_path / "meta.toml"
    meta.write_text('[operator]\nid = "op7"\n\n[object]\nname = "glass"\nheight_m = 0.12\n')
    urdf = tmp_path / "hand.urdf"
    urdf.write_text(URDF)
    proc, endpoint = start_record_process(tmp_path, "cli-test", "--metadata", str(meta), "--urdf", str(urdf))
    try:
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            time.sleep(0.5)
            pub = bus.publisher(topics.EVENTS)  # reliable
            for i in range(20):
                pub.put(codec.encode(codec.STRING, codec.string_msg(json.dumps({"kind": "probe", "i": i}))))
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert topics.EVENTS in out
    with Recording(tmp_path / "cli-test.mcap") as rec:
        assert [e["i"] for e in rec.events()] == list(range(20))
        assert rec.session_id == "cli-test"
        assert rec.metadata_values("object") == {"name": "glass", "height_m": 0.12}
        assert rec.metadata_values("operator") == {"id": "op7"}
        assert rec.attachments()["hand.urdf"].decode() == URDF


def test_foreign_and_damaged_files_are_clear_errors(tmp_path):
    from mcap.writer import Writer

    plain = tmp_path / "plain.mcap"
    with open(plain, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("point", "jsonschema", b"{}")
        w.add_message(w.register_channel("/p", "json", sid), 0, b"{}", 0)
        w.finish()
    with pytest.raises(RecordingError, match="foreign MCAP: profile ''"):
        Recording(plain)
    ros2 = tmp_path / "ros2.mcap"
    from recordings.mcap_writer import SessionWriter

    with SessionWriter(ros2) as w:
        w.channel_id("/js", codec.JOINT_STATE, codec.msgdef_text(codec.JOINT_STATE))
    with pytest.raises(RecordingError, match="not an exograsp recording"):
        Recording(ros2)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        Recording(empty)
    with pytest.raises(RecordingError, match="cannot open"):
        Recording(tmp_path / "missing.mcap")
    from exograsp.cli import main

    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("operator = 'ann'\n")
    assert main(["record", "--out", str(tmp_path), "--metadata", str(bad_toml), "--duration", "0.1",
                 "--listen", f"tcp/127.0.0.1:{free_port()}"]) == 1


def test_recorder_config_from_toml(tmp_path):
    path = tmp_path / "rec.toml"
    path.write_text('[recorder]\ncompression = "lz4"\nflush_period_s = 0.1\n')
    config = RecorderConfig.from_toml(path)
    assert (config.compression, config.flush_period_s, config.queue_size) == ("lz4", 0.1, 200_000)
    path.write_text('[recorder]\nflush_every = 3\n')
    with pytest.raises(RecordingError, match="unknown recorder settings \\['flush_every'\\]; valid: "):
        RecorderConfig.from_toml(path)
    with pytest.raises(RecordingError, match="flush_period_s must be > 0"):
        RecorderConfig(flush_period_s=0)
    with LocalBus() as bus, pytest.raises(RecordingError, match="unknown compression 'lzma'"):
        Recorder(bus, tmp_path / "c.mcap", {}, SimClock(), config=RecorderConfig(compression="lzma"))
    assert not (tmp_path / "c.mcap").exists()


def test_the_fast_message_path_writes_the_bytes_mcap_writes(tmp_path):
    from recordings.mcap_writer import SessionWriter

    traffic_items = []

    class Capture:
        def publisher(self, key):
            return type("P", (), {"put": lambda self, payload: traffic_items.append((key, payload))})()

    run_traffic(SessionTraffic(Capture(), SimClock()), 0.5)
    files = {}
    for fast in (True, False):
        path = tmp_path / f"{fast}.mcap"
        with SessionWriter(path, chunk_size_bytes=4096, fast=fast) as w:
            assert (w._fast is not None) == fast  # the fast path is taken with this mcap
            for i, (key, payload) in enumerate(traffic_items):
                if not w.has_channel(key):
                    spec = topics.TOPICS[key]
                    w.channel_id(key, spec.msg_type, codec.msgdef_text(spec.msg_type), {"msg_type": spec.msg_type})
                w.write(key, payload, 10_000 + 7 * i - (i % 3), 5 * i)  # log times not monotonic
                if i % 500 == 0:
                    w.flush()
        files[fast] = path.read_bytes()
    assert len(traffic_items) > 400 and files[True] == files[False]


@pytest.mark.parametrize("msg_type", [codec.JOINT_STATE, codec.POSE_STAMPED])
def test_validation_rejects_every_mutation_the_full_decoder_rejects(msg_type):
    """The recorder's cheap check (a layout once per size, then compared) against
    ``codec.decode`` on mutations of valid payloads: it rejects all that decode rejects."""
    from recordings.cdr_check import check_payload
    from teleop.errors import CodecError

    good = {codec.JOINT_STATE: [codec.encode(codec.JOINT_STATE, codec.joint_state(["a", "bc"], [0.1, 0.2], [1, 2],
                                                                                 stamp_s=1.5)),
                                codec.encode(codec.JOINT_STATE, codec.joint_state(["ab", "c"], [0.3, 0.4], [],
                                                                                 [5, 6], stamp_s=2.0))],
            codec.POSE_STAMPED: [codec.encode(codec.POSE_STAMPED, codec.pose_stamped([1, 2, 3], [1, 0, 0, 0], 1.0)),
                                 codec.encode(codec.POSE_STAMPED, codec.pose_stamped([1, 2, 3], [1, 0, 0, 0], 2.0,
                                                                                     frame_id="wrld"))]}[msg_type]
    rng = np.random.default_rng(7)
    kept, checked = None, 0
    for trial in range(3000):
        base = bytearray(good[trial % 2])
        kept = check_payload(msg_type, bytes(base), kept)  # a valid one first: its layout is kept
        kind = trial % 4
        if kind == 0:
            base[rng.integers(len(base))] = rng.integers(256)
        elif kind == 1:
            base = base[:rng.integers(len(base))]
        elif kind == 2:
            base += bytes(rng.integers(0, 256, rng.integers(1, 9), dtype=np.uint8))
        else:
            at = rng.integers(len(base) - 4)
            base[at:at + 4] = int(rng.integers(0, 40)).to_bytes(4, "little")
        data = bytes(base)
        try:
            codec.decode(msg_type, data)
        except CodecError:
            with pytest.raises(Exception):
                check_payload(msg_type, data, kept)
            checked += 1
    assert checked > 300


def test_zenoh_intake_counts_drops_and_survives_the_bus_closing_first(tmp_path):
    """Over Zenoh the samples wait in Zenoh's FIFO channel and the intake thread queues them:
    a full queue drops and counts (every reliable event is received, written or dropped),
    and a bus closed before the recorder ends the intake quietly."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with ZenohBus(BusConfig(listen=(endpoint,))) as rbus, ZenohBus(BusConfig(connect=(endpoint,))) as pbus:
        rec = Recorder(rbus, tmp_path / "d.mcap", {}, WallClock(), config=RecorderConfig(queue_size=8))
        pub = pbus.publisher(topics.EVENTS)  # reliable, congestion block: nothing lost on the way
        deadline = time.monotonic() + 5.0
        while not rec.stats() and time.monotonic() < deadline:
            pub.put(codec.json_payload({"kind": "probe"}))
            time.sleep(0.05)
        n_probes = rec.stats()[topics.EVENTS].received
        for i in range(2000):
            pub.put(codec.json_payload({"kind": "seq", "i": i}))
        time.sleep(1.0)
    assert rec.error is None
    c = rec.close()[topics.EVENTS]
    assert c.received >= n_probes + 2000 and c.received == c.written + c.dropped and c.dropped > 0
    with Recording(tmp_path / "d.mcap") as r:
        assert r.message_counts[topics.EVENTS] == c.written
        assert r.metadata_values("exograsp.recorder_stats")[topics.EVENTS]["dropped"] == c.dropped


def test_on_zenoh_log_times_are_arrival_times_even_when_the_intake_is_late(tmp_path, monkeypatch, capsys):
    """A recorder bus that stamps arrivals (``ZenohBus(stamp_arrivals=True)``, as ``exograsp
    record`` opens it) dates each message when Zenoh took it in, not when the intake thread got
    to it: with the intake held up for 0.2 s, 20 events put 5 ms apart keep their spacing (taken
    late, they would share one stamp), and none is dated before its put although every other
    Unix-time read comes 1 ms late. A publisher whose session stamps its own puts keeps its
    stamp; those messages fall back to the intake's time and are counted."""
    from teleop.bus.transport import ZenohFifo

    real_take, held, real_unix_ns, calls, armed = ZenohFifo.take, [], time.time_ns, [0], False

    def paused_unix_ns():  # every other read comes 1 ms late: the intake paused between its two clocks
        calls[0] += 1
        if calls[0] % 2:
            time.sleep(0.001)
        return real_unix_ns()

    monkeypatch.setattr(time, "time_ns", paused_unix_ns)

    def late_take(self, limit, wait=False):
        if armed and not held:  # the intake's next look waits 0.2 s: the events then wait in Zenoh's channel
            held.append(time.sleep(0.2))
        return real_take(self, limit, wait)

    monkeypatch.setattr(ZenohFifo, "take", late_take)
    endpoint, path = f"tcp/127.0.0.1:{free_port()}", tmp_path / "t.mcap"
    with ZenohBus(BusConfig(listen=(endpoint,)), stamp_arrivals=True) as rbus, \
            ZenohBus(BusConfig(connect=(endpoint,))) as pbus, \
            ZenohBus(BusConfig(connect=(endpoint,)), stamp_arrivals=True) as stamping:
        time.sleep(0.5)  # the sessions meet
        recorder = Recorder(rbus, path, META, WallClock())
        pub, other = pbus.publisher(topics.EVENTS, lossless=True), stamping.publisher(topics.EVENTS, lossless=True)
        time.sleep(0.5)  # the recorder's subscription reaches both publishers (else their first puts go nowhere)
        put_ns, armed = [], True
        for i in range(20):
            put_ns.append(time.perf_counter_ns())  # WallClock: the recorder's log times are perf_counter
            pub.put(codec.json_payload({"kind": "seq", "i": i}))
            time.sleep(0.005)
        for i in range(5):
            other.put(codec.json_payload({"kind": "stamped", "i": i}))
        deadline = time.monotonic() + 5.0
        while recorder.stats().get(topics.EVENTS, None) is None or recorder.stats()[topics.EVENTS].written < 25:
            assert time.monotonic() < deadline, recorder.stats()
            time.sleep(0.02)
        recorder.close()
    with Recording(path) as rec:
        raws = list(rec.raw_messages([topics.EVENTS]))
    seq = [(codec.json_from_payload(r.data), r.log_time_ns) for r in raws]
    log_ns = np.array([t for e, t in seq if e["kind"] == "seq"])
    assert [e["i"] for e, _ in seq if e["kind"] == "seq"] == list(range(20))
    lag_ms = (log_ns - np.array(put_ns)) * 1e-6  # arrival after the put: loopback transit only
    assert np.all(lag_ms > 0.0) and np.all(lag_ms < 5.0), lag_ms  # never before its put
    assert np.median(np.diff(log_ns)) * 1e-6 == pytest.approx(5.0, abs=1.5)
    assert held and recorder.intake_stamped == 5 and recorder.arrival_stamped == 20
    assert rec_stats(path)["log_times"] == {"arrival": 20, "intake": 5}
    from exograsp.cli import main

    capsys.readouterr()
    assert main(["recordings", "info", str(path)]) == 0
    assert "log times: 20 messages at their arrival in Zenoh, 5 when the recorder's intake took them" in capsys.readouterr().out


def rec_stats(path: Path) -> dict:
    """The ``recorder_stats`` record of a recording."""
    with Recording(path) as rec:
        return rec.metadata_values("exograsp.recorder_stats")
