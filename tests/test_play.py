"""``recordings play``: a recording published back onto a real bus, into a fresh recorder."""

from __future__ import annotations

import os
import time
from collections import defaultdict

import numpy as np
import pytest

from exograsp.cli import main
from recordings.errors import RecordingError
from recordings.play import play
from recordings.reader import Recording
from recordings.recorder import Recorder
from teleop.bus import BusConfig, LocalBus, ZenohBus
from teleop.bus import topics as T
from tests.test_recorder import META, free_port, record_lockstep


def test_play_into_a_fresh_recorder_gives_the_same_messages(tmp_path):
    src, dst = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record_lockstep(src, 0.5, {10: "s", 50: "m", 90: "e"})
    with LocalBus() as bus:  # the real recorder on its wall clock, the in-process bus (no network losses)
        recorder = Recorder(bus, dst, META)
        sent = play(src, bus)
        recorder.close()
    with Recording(src) as a, Recording(dst) as b:
        ra, rb = list(a.raw_messages()), list(b.raw_messages())
        assert sent == len(ra) and a.message_counts == b.message_counts
        by_a, by_b = defaultdict(list), defaultdict(list)
        for m in ra:
            by_a[m.topic].append(m)
        for m in rb:
            by_b[m.topic].append(m)
        for topic, msgs in by_a.items():  # payload bytes and order per topic
            assert [m.data for m in by_b[topic]] == [m.data for m in msgs], topic
        assert [m.data for m in rb] == [m.data for m in ra]  # and the global order
        # relative timing: arrival offsets follow the recorded ones (a loose bound: a loaded machine's sleeps)
        ta = np.array([m.log_time_ns for m in ra]) - ra[0].log_time_ns
        tb = np.array([m.log_time_ns for m in rb]) - rb[0].log_time_ns
        err_ms = np.abs(tb - ta) * 1e-6
        assert np.percentile(err_ms, 99) < 20.0, np.percentile(err_ms, 99)


def test_play_rate_loop_and_topics_and_bad_input(tmp_path):
    src = tmp_path / "a.mcap"
    record_lockstep(src, 0.2)
    got = []
    with LocalBus() as bus:
        bus.subscribe("exograsp/**", lambda k, p: got.append(str(k)))
        t0 = time.perf_counter()
        n = play(src, bus, rate=4.0, topics=["exograsp/hand/commands"])
        assert time.perf_counter() - t0 < 0.2  # 0.2 s at 4x
        assert n == len(got) == 20 and set(got) == {"exograsp/hand/commands"}
        k = [0]
        n = play(src, bus, rate=50.0, loop=True, topics=["exograsp/hand/commands"],
                 stop=lambda: (k.__setitem__(0, k[0] + 1) or k[0] > 50))
        assert n == 50  # went round more than twice
        with pytest.raises(RecordingError, match="not recorded"):
            play(src, bus, topics=["exograsp/nope"])
        with pytest.raises(RecordingError, match="rate"):
            play(src, bus, rate=0)
        with pytest.raises(RecordingError, match="fifo-priority"):
            play(src, bus, fifo_priority=100)
        policy = os.sched_getscheduler(0)  # under SCHED_FIFO while playing (when allowed), given back after
        assert play(src, bus, rate=50.0, topics=["exograsp/hand/commands"], fifo_priority=10) == 20
        assert os.sched_getscheduler(0) == policy
    assert main(["recordings", "play", str(tmp_path / "missing.mcap")]) == 1


def test_a_slow_read_before_a_pause_in_the_file_does_not_end_the_play_early(tmp_path, monkeypatch):
    """After one slow read (15 ms: a stalled disk or CPU) the player stops reading ahead while
    the next put is closer than 1.5x that; a pause in the file (12 ms) then left only the next
    message buffered, and the pass ended with it, the rest of the file unplayed."""
    from hardware.clock import SimClock
    from recordings.traffic import SessionTraffic, run_traffic

    src, clock = tmp_path / "pause.mcap", SimClock()
    with LocalBus() as bus:
        recorder = Recorder(bus, src, META, clock)
        traffic = SessionTraffic(bus, clock)
        run_traffic(traffic, 0.8)  # longer than the player reads ahead (AHEAD_S)
        clock.advance_s(0.012)  # nothing on the bus for 12 ms + a period
        run_traffic(traffic, 0.1)
        recorder.close()
    with Recording(src) as rec:
        total = sum(rec.message_counts.values())
    slow = Recording.raw_messages

    def slow_third(self, *args, **kwargs):
        for i, message in enumerate(slow(self, *args, **kwargs)):
            if i == 2:
                time.sleep(0.015)
            yield message

    monkeypatch.setattr(Recording, "raw_messages", slow_third)
    got = []
    with LocalBus() as bus:
        bus.subscribe("exograsp/**", lambda k, p: got.append(k))
        assert play(src, bus) == len(got) == total


def test_the_player_reads_ahead_only_once_its_last_put_had_time_to_go_out(tmp_path, monkeypatch):
    """Zenoh sends a put on its own threads; a read right after a burst of puts delayed the
    burst's delivery by 1-2 ms (benchmarks/play_timing.py). Reads start QUIET_S (1 ms) after
    the last put, not between the puts of a burst nor right after it."""
    from recordings.play import QUIET_S

    src = tmp_path / "a.mcap"
    record_lockstep(src, 1.5)  # bursts every 5 ms, longer than the read-ahead (0.5 s)
    reads, puts, clock, plain = [], [], time.perf_counter, Recording.raw_messages

    def timed(self, *args, **kwargs):
        for message in plain(self, *args, **kwargs):
            reads.append(clock())
            yield message

    monkeypatch.setattr(Recording, "raw_messages", timed)
    with LocalBus() as bus:
        bus.subscribe("exograsp/**", lambda k, p: puts.append(clock()))
        assert play(src, bus) == len(puts)
    reads, puts = np.array(reads), np.array(puts)
    during = reads[reads > puts[0]]  # read while playing (the first AHEAD_S is read before)
    since_put = during - puts[np.searchsorted(puts, during) - 1]
    assert during.size > 1000
    assert np.mean(since_put < 0.9 * QUIET_S) < 0.01, np.mean(since_put < 0.9 * QUIET_S)


def test_played_topics_are_published_lossless_on_zenoh():
    """The loop topics' own QoS drops under congestion (best effort); what play declares is
    reliable with congestion block, batched, the topic's priority kept."""
    import zenoh

    with ZenohBus(BusConfig(listen=(f"tcp/127.0.0.1:{free_port()}",))) as bus:
        own = bus.publisher(T.HAND_CHANNEL_STATES)
        played = bus.publisher(T.HAND_CHANNEL_STATES, lossless=True)
        assert own._pub.congestion_control == zenoh.CongestionControl.DROP
        assert own._pub.reliability == zenoh.Reliability.BEST_EFFORT
        assert played._pub.congestion_control == zenoh.CongestionControl.BLOCK
        assert played._pub.reliability == zenoh.Reliability.RELIABLE
        assert played._pub.priority == own._pub.priority
        # batched: an express put takes a whole batch of its priority's 2-deep queue, so a burst of
        # three on one priority would block the player until Zenoh's sending thread ran
        assert own.qos["express"] and not played.qos["express"]
