"""Episodes from session events, the key reader, and non-destructive label/trim edits."""

from __future__ import annotations

import hashlib
import os
import pty
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from exograsp.cli import main
from hardware.clock import SimClock
from recordings.episodes import Episode, build_episodes, read_edits, sidecar_path
from recordings.errors import RecordingError
from recordings.keys import KeyEvents, read_keys
from recordings.reader import Recording
from teleop.bus import codec, topics
from teleop.bus import LocalBus
from tests.test_recorder import record_lockstep

S = 1_000_000_000


def ev(kind: str, t_s: float, **fields) -> dict:
    return {"kind": kind, "log_time_ns": int(t_s * S), **fields}


def test_build_episodes_follows_the_event_rules():
    events = [
        ev("stable_grasp", 0.5),  # before any episode: ignored
        ev("episode_start", 1, episode=0, label="large_diameter"),
        ev("stable_grasp", 2),
        ev("stable_grasp", 2.5),
        ev("episode_stop", 3, outcome="success"),
        ev("episode_start", 4, episode=1, label="tripod"),
        ev("redo", 5),
        ev("episode_start", 5, episode=2, label="tripod"),
        ev("stable_grasp", 6),
        ev("episode_start", 7, episode=3, label="lateral_pinch"),  # interrupts episode 2
        ev("episode_stop", 8, outcome="failure", label="lateral_tripod"),
        ev("discard", 9),  # discards the stopped episode 3
        ev("episode_start", 10, episode=4),
        ev("unknown_kind", 10.5),
    ]
    eps = build_episodes(events)
    assert eps == [
        Episode(0, 0, 1 * S, 3 * S, "success", "large_diameter", (2 * S, int(2.5 * S))),
        Episode(1, 1, 4 * S, 5 * S, "discarded", "tripod", (), True, "redo"),
        Episode(2, 2, 5 * S, 7 * S, "interrupted", "tripod", (6 * S,)),
        Episode(3, 3, 7 * S, 8 * S, "failure", "lateral_tripod", (), True, "discard"),
        Episode(4, 4, 10 * S, None, "incomplete", "", ()),
    ]
    assert eps[4].contains(99 * S) and not eps[0].contains(4 * S)


def test_keys_publish_the_events_that_build_the_episodes(tmp_path):
    clock = SimClock()
    received = []
    with LocalBus() as bus:
        bus.subscribe(topics.EVENTS, lambda k, p: received.append(codec.decode(codec.STRING, p).data))
        keys = KeyEvents(bus, clock, label="power_sphere")
        for key in "smye":  # y means nothing (x is the e-stop)
            keys.handle_key(key)
            clock.advance_s(1.0)
        keys.set_label("tripod")
        for key in "sRmf":  # upper case works too
            keys.handle_key(key)
            clock.advance_s(1.0)
    kinds = [e["kind"] for e in keys.published]
    assert kinds == ["episode_start", "stable_grasp", "episode_stop", "episode_start", "redo", "episode_start",
                     "stable_grasp", "episode_stop"]
    assert len(received) == len(kinds)
    assert keys.published[2]["outcome"] == "success" and keys.published[-1]["outcome"] == "failure"
    assert [e["episode"] for e in keys.published] == [0, 0, 0, 1, 1, 2, 2, 2]
    assert keys.published[3]["stamp_s"] == 4.0


def test_recorded_session_yields_episodes_and_edits_never_touch_the_recording(tmp_path, capsys):
    path = tmp_path / "s.mcap"
    # 200 Hz ticks: start at 0.5 s, stable at 1.0 s, end at 1.5 s; then start 2.0, redo 2.5, stable 3.0, fail 3.5
    record_lockstep(path, 4.0, {100: "s", 200: "m", 300: "e", 400: "s", 500: "r", 600: "m", 700: "f"})
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    with Recording(path) as rec:
        eps = rec.episodes()
        assert [(e.outcome, e.discarded, e.label) for e in eps] == [
            ("success", False, "large_diameter"), ("discarded", True, "large_diameter"),
            ("failure", False, "large_diameter")]
        assert [len(e.stable_ns) for e in eps] == [1, 0, 1]
        start_ns = rec.start_ns
        assert eps[0].stable_ns[0] - start_ns == 1_000_000_000  # tick 200 is at 1.000 s
    assert main(["recordings", "label", str(path), "2", "lateral"]) == 0
    assert main(["recordings", "trim", str(path), "0", "--start", "0.8", "--stop", "1.4"]) == 0
    assert main(["recordings", "trim", str(path), "2", "--stop", "3.2"]) == 0
    assert hashlib.sha256(path.read_bytes()).hexdigest() == digest
    assert [e["op"] for e in read_edits(path)] == ["label", "trim", "trim"]
    with Recording(path) as rec:
        eps = rec.episodes()
    assert eps[2].label == "feix_16_lateral" and eps[2].edited == ("label", "trim")
    assert eps[2].stop_ns - start_ns == 3_200_000_000 and len(eps[2].stable_ns) == 1
    assert (eps[0].start_ns - start_ns, eps[0].stop_ns - start_ns) == (800_000_000, 1_400_000_000)
    assert eps[0].stable_ns == (start_ns + 1_000_000_000,)
    assert main(["recordings", "trim", str(path), "0", "--start", "1.2"]) == 0  # the mark falls outside
    with Recording(path) as rec:
        assert rec.episodes()[0].stable_ns == ()
    capsys.readouterr()
    assert main(["recordings", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "label=feix_16_lateral" in out and "DISCARDED(redo)" in out and "edited:label,trim" in out
    sidecar_path(path).unlink()  # removing the sidecar restores the recorded episodes
    with Recording(path) as rec:
        assert rec.episodes()[2].label == "large_diameter"


def test_bad_edits_are_clear_errors(tmp_path, capsys):
    path = tmp_path / "s.mcap"
    record_lockstep(path, 1.0, {10: "s", 50: "e"})
    with Recording(path) as rec:
        from recordings.episodes import label_episode, trim_episode

        with pytest.raises(RecordingError, match="no episode 5; the session has 1"):
            label_episode(rec, 5, "tripod")
        with pytest.raises(RecordingError, match="must be a non-empty text"):
            label_episode(rec, 0, "  ")
        with pytest.raises(RecordingError, match="must be after"):
            trim_episode(rec, 0, 2.0, 1.0)
        with pytest.raises(RecordingError, match="--start and/or --stop"):
            trim_episode(rec, 0)
    assert main(["recordings", "label", str(path), "3", "tripod"]) == 1
    assert "no episode 3" in capsys.readouterr().err
    assert not sidecar_path(path).exists()
    sidecar_path(path).write_bytes(b"garbage")
    with Recording(path) as rec, pytest.raises(RecordingError, match="unreadable edits sidecar"):
        rec.episodes()


def test_read_keys_from_a_pipe_and_a_terminal():
    got = []
    r, w = os.pipe()
    os.write(w, b"sme")
    os.close(w)
    read_keys(got.append, threading.Event(), fd=r)  # returns at end of input
    os.close(r)
    assert got == ["s", "m", "e"]

    master, slave = pty.openpty()
    stop, got = threading.Event(), []
    thread = threading.Thread(target=read_keys, args=(got.append, stop, slave, 0.02))
    thread.start()
    time.sleep(0.1)
    os.write(master, b"dr")  # no Enter: cbreak mode delivers each key
    deadline = time.monotonic() + 5
    while len(got) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    stop.set()
    thread.join(timeout=5)
    os.close(master)
    os.close(slave)
    assert got == ["d", "r"]


@given(st.lists(st.tuples(st.sampled_from(["episode_start", "stable_grasp", "episode_stop", "discard", "redo",
                                           "watchdog"]), st.integers(0, 50)), max_size=40))
def test_any_event_sequence_gives_consistent_episodes(seq):
    events, t = [], 0
    for kind, dt in seq:
        t += dt
        events.append({"kind": kind, "log_time_ns": t, "outcome": "success", "label": "x"})
    eps = build_episodes(events)
    assert [e.index for e in eps] == list(range(len(eps)))
    assert len(eps) == sum(k == "episode_start" for k, _ in seq)
    for e in eps:
        assert all(e.contains(m) for m in e.stable_ns)
        assert e.stop_ns is None or e.start_ns <= e.stop_ns
        assert e.discarded == (e.discard_reason in ("discard", "redo"))
    assert all(a.start_ns <= b.start_ns for a, b in zip(eps, eps[1:]))
    assert sum(len(e.stable_ns) for e in eps) <= sum(k == "stable_grasp" for k, _ in seq)
