"""LeRobot v3 export: layout, metadata and frame values checked against the recording
(sample-and-hold at the frame times), without torch or lerobot."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from exograsp.cli import main
from recordings.episodes import Episode, label_episode, trim_episode
from recordings.errors import RecordingError
from recordings.lerobot_export import FEATURES, MAX_GAP_FRAMES, episode_frames
from recordings.reader import JointStateSeries, Recording
from teleop.bus import topics
from tests.test_recorder import record_lockstep


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "s.mcap"
    # episode 0 kept (0.1 .. 1.0 s), episode 1 discarded, episode 2 kept (1.5 .. 1.9 s)
    record_lockstep(path, 2.0, {20: "s", 100: "m", 200: "e", 220: "s", 260: "d", 300: "s", 380: "e"})
    with Recording(path) as rec:
        label_episode(rec, 2, "tripod")
        trim_episode(rec, 0, start_s=0.2)
    return path


def test_export_writes_the_v3_layout_with_values_of_the_recording(recording, tmp_path):
    out = tmp_path / "ds"
    assert main(["export", str(recording), "--format", "lerobot", "--fps", "30", "--out", str(out)]) == 0
    for f in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
              "data/chunk-000/file-000.parquet"):
        assert (out / f).is_file(), f
    info = json.loads((out / "meta/info.json").read_text())
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    tasks = pq.read_table(out / "meta/tasks.parquet")
    with Recording(recording) as rec:
        kept = [ep for ep in rec.episodes() if not ep.discarded]
        series = {t: rec.joint_states(t) for t in (topics.HAND_CHANNEL_STATES, topics.HAND_COMMANDS,
                                                     topics.EXO_JOINT_STATES)}
    assert len(kept) == 2 and info["total_episodes"] == len(episodes) == 2  # the discarded one left out
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["features"]["observation.state"]["shape"] == [9 + 9 + 14]
    assert info["features"]["action"]["shape"] == [9]
    assert len(info["features"]["observation.state"]["names"]) == 32
    # frame count = duration x fps (+1 for t = 0), no frame missing in a complete recording
    for ep, row in zip(kept, episodes):
        assert row["length"] == int(np.floor((ep.stop_ns - ep.start_ns) * 1e-9 * 30 + 1e-9)) + 1
        assert row["missing_frames"] == 0
    assert abs((kept[0].start_ns - rec.start_ns) * 1e-9 - 0.2) < 1e-6  # the trim edit applied
    assert info["total_frames"] == len(data["index"]) == sum(r["length"] for r in episodes)
    assert data["index"] == list(range(info["total_frames"]))
    assert kept[1].label.endswith("tripod")  # the label edit applied
    assert [r["tasks"] for r in episodes] == [[ep.label] for ep in kept]
    assert tasks.column("task").to_pylist() == [ep.label for ep in kept]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    assert episodes[1]["dataset_from_index"] == episodes[0]["dataset_to_index"] == episodes[0]["length"]
    # every frame equals the newest recorded message at its time (sample and hold)
    state, action = np.array(data["observation.state"]), np.array(data["action"])
    for k in range(0, len(data["index"]), 7):
        ep = kept[data["episode_index"][k]]
        t_ns = ep.start_ns + round(data["frame_index"][k] * 1e9 / 30)
        chan = series[topics.HAND_CHANNEL_STATES]
        i = chan.index_at(t_ns)
        np.testing.assert_allclose(state[k, :9], chan.position[i], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(state[k, 9:18], chan.effort[i], rtol=1e-6, atol=1e-6)
        exo = series[topics.EXO_JOINT_STATES]
        np.testing.assert_allclose(state[k, 18:], exo.position[exo.index_at(t_ns)], rtol=1e-6, atol=1e-6)
        cmd = series[topics.HAND_COMMANDS]
        np.testing.assert_allclose(action[k], cmd.position[cmd.index_at(t_ns)], rtol=1e-6, atol=1e-6)
        assert abs(data["timestamp"][k] - data["frame_index"][k] / 30) < 1e-5
    stats = json.loads((out / "meta/stats.json").read_text())
    np.testing.assert_allclose(stats["action"]["mean"], action.mean(0), rtol=1e-5, atol=1e-7)
    assert stats["observation.state"]["count"] == [len(state)]
    assert main(["export", str(recording), "--format", "lerobot", "--out", str(out)]) == 1  # no --force
    assert main(["export", str(recording), "--format", "lerobot", "--out", str(out), "--force",
                 "--label", kept[1].label]) == 0
    assert json.loads((out / "meta/info.json").read_text())["total_episodes"] == 1


def test_frames_across_a_gap_of_more_than_two_frames_are_missing():
    fps = 10.0
    t_ns = np.array([0, 100, 200, 600, 700, 800, 900, 1000], dtype=np.int64) * 1_000_000  # a 400 ms gap
    n = len(t_ns)

    def s(topic, names):
        j = len(names)
        v = np.arange(n * j, dtype=float).reshape(n, j)
        return JointStateSeries(topic, tuple(names), t_ns, t_ns * 1e-9, v, v, v + 0.5)

    from recordings.lerobot_export import _ORDER

    series = {t: s(t, _ORDER[t]) for parts in FEATURES.values() for t, _, _ in parts}

    class Rec:
        end_ns = int(t_ns[-1])
        path = type("P", (), {"name": "x.mcap"})()

    ep = Episode(0, 0, 0, int(t_ns[-1]), "success", "")
    frames = episode_frames(Rec, ep, series, fps)
    # frames at 0..1.0 s; 0.5 s has its newest message at 0.2 s (3 frames old > 2): missing
    assert MAX_GAP_FRAMES == 2 and frames.missing == 1
    np.testing.assert_allclose(frames.t_s, [0, .1, .2, .3, .4, .6, .7, .8, .9, 1.0], atol=1e-9)
    k = list(np.round(frames.t_s, 3)).index(0.4)  # held from 0.2 s (2 frames old: kept, value of that message)
    np.testing.assert_array_equal(frames.values["action"][k], series[topics.HAND_COMMANDS].position[2])


def test_export_refuses_recordings_without_kept_episodes(tmp_path):
    from recordings.lerobot_export import export_lerobot

    path = tmp_path / "s.mcap"
    record_lockstep(path, 0.3)  # no episode marked
    with pytest.raises(RecordingError, match="nothing to export"):
        export_lerobot([path], tmp_path / "ds", progress=False)
    with pytest.raises(RecordingError, match="fps"):
        export_lerobot([path], tmp_path / "ds", fps=0, progress=False)
