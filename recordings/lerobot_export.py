"""Export recordings as a LeRobot v3 dataset: one LeRobot episode per kept recorded episode.

Layout (LeRobot ``codebase_version`` v3.0): ``meta/info.json`` (schema, fps, path
templates), ``meta/stats.json`` (min/max/mean/std/count per feature), ``meta/tasks.parquet``
(task string → ``task_index``, the task as the pandas index), ``meta/episodes/chunk-000/
file-000.parquet`` (one row per episode: length, tasks, row range, per-episode stats) and
``data/chunk-000/file-000.parquet`` (one row per frame).

Frames: ``t_k = start + k / fps`` for ``k = 0 .. floor(duration * fps)`` of each episode
(edits applied, discarded episodes excluded). Each stream is sampled and held: the frame
takes the newest message received at or before ``t_k`` (no interpolation, so every value is
a recorded one). A frame whose newest message on a stream is older than ``MAX_GAP_FRAMES``
frames is missing and left out (its ``timestamp`` gap shows it); ``frame_index`` counts
the frames written. Features: ``observation.state`` = SVH channel positions [rad] and
currents [A] and the operator joints [rad]; ``action`` = the SVH channel position commands
[rad]; ``observation.effort`` = U-HEx actuator torques applied [N m];
``observation.feedback_torque`` = the reflected operator joint torques [N m]; ``task`` =
the episode's label.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from hardware import svh, uhex
from recordings.errors import RecordingError
from recordings.export import iter_recording_files
from recordings.reader import JointStateSeries, Recording
from teleop.bus import topics as T

CODEBASE_VERSION = "v3.0"
MAX_GAP_FRAMES = 2
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
UNLABELLED = "unlabelled grasp"


def _short(names):
    return [n.removeprefix("Right_Hand_").removeprefix("UHEx_") for n in names]


#: feature → (topic, JointState field, names) parts, concatenated in order
FEATURES: dict[str, list[tuple[str, str, list[str]]]] = {
    "observation.state": [(T.HAND_CHANNEL_STATES, "position", [f"{n}.pos_rad" for n in _short(svh.CHANNEL_FULL_NAMES)]),
                          (T.HAND_CHANNEL_STATES, "effort", [f"{n}.current_a" for n in _short(svh.CHANNEL_FULL_NAMES)]),
                          (T.EXO_JOINT_STATES, "position", [f"operator.{n}_rad" for n in _short(uhex.JOINT_FULL_NAMES)])],
    "action": [(T.HAND_COMMANDS, "position", [f"{n}.target_rad" for n in _short(svh.CHANNEL_FULL_NAMES)])],
    "observation.effort": [(T.EXO_MOTOR_STATES, "effort", [f"{n}_nm" for n in _short(uhex.ACTUATOR_FULL_NAMES)])],
    "observation.feedback_torque": [(T.FEEDBACK, "effort", [f"{n}_nm" for n in _short(uhex.JOINT_FULL_NAMES)])],
}
_ORDER = {T.HAND_CHANNEL_STATES: svh.CHANNEL_FULL_NAMES, T.HAND_COMMANDS: svh.CHANNEL_FULL_NAMES,
          T.EXO_JOINT_STATES: uhex.JOINT_FULL_NAMES, T.EXO_MOTOR_STATES: uhex.ACTUATOR_FULL_NAMES,
          T.FEEDBACK: uhex.JOINT_FULL_NAMES}
INDEX_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64",
                  "task_index": "int64"}


@dataclass(frozen=True)
class EpisodeFrames:
    """The frames of one episode: ``t_s`` (F,) from its start, ``values`` feature → (F, n)."""

    task: str
    t_s: np.ndarray
    values: dict[str, np.ndarray]
    missing: int
    source: str


def _ordered(s: JointStateSeries, field: str, topic: str) -> np.ndarray:
    values = getattr(s, field)
    names = s.names or _ORDER[topic]  # hand commands may leave the names empty: channel order
    try:
        cols = [names.index(n) for n in _ORDER[topic]]
    except ValueError as exc:
        raise RecordingError(f"{s.topic}: joint names {names} lack one of {_ORDER[topic]}") from exc
    return values[:, cols]


def episode_frames(rec: Recording, ep, series: dict[str, JointStateSeries], fps: float) -> EpisodeFrames:
    """Sample and hold every stream of ``series`` at the frame times of ``ep`` (module docstring)."""
    stop_ns = ep.stop_ns if ep.stop_ns is not None else rec.end_ns
    n = int(np.floor((stop_ns - ep.start_ns) * 1e-9 * fps + 1e-9)) + 1
    t_ns = ep.start_ns + np.round(np.arange(n) * 1e9 / fps).astype(np.int64)
    ok = np.ones(n, dtype=bool)
    values: dict[str, np.ndarray] = {}
    for feature, parts in FEATURES.items():
        cols = []
        for topic, field, _ in parts:
            s = series[topic]
            i = np.searchsorted(s.log_time_ns, t_ns, side="right") - 1
            have = i >= 0
            age_ns = np.where(have, t_ns - s.log_time_ns[np.maximum(i, 0)], np.iinfo(np.int64).max)
            ok &= have & (age_ns <= MAX_GAP_FRAMES * 1e9 / fps)
            cols.append(_ordered(s, field, topic)[np.maximum(i, 0)])
        values[feature] = np.concatenate(cols, axis=1)
    ok &= np.all(np.concatenate([np.isfinite(v) for v in values.values()], axis=1), axis=1)
    return EpisodeFrames(ep.label or UNLABELLED, (t_ns[ok] - ep.start_ns) * 1e-9,
                         {k: v[ok].astype(np.float32) for k, v in values.items()}, int((~ok).sum()), rec.path.name)


def recording_episodes(rec: Recording, fps: float, label: str | None = None,
                       outcome: str | None = None) -> list[EpisodeFrames]:
    """The frames of every kept episode of ``rec`` (not discarded; only ``label``/``outcome``
    when given); ``RecordingError`` if a stream is missing."""
    needed = sorted({topic for parts in FEATURES.values() for topic, _, _ in parts})
    missing = [t for t in needed if t not in rec.channels]
    if missing:
        raise RecordingError(f"{rec.path}: cannot export to LeRobot: topics {', '.join(missing)} were not recorded")
    kept = [ep for ep in rec.episodes() if not ep.discarded and (not label or ep.label == label)
            and (not outcome or ep.outcome == outcome)]
    if not kept:
        return []
    series = rec.joint_state_series(needed)
    return [episode_frames(rec, ep, series, fps) for ep in kept]


def _stats(x: np.ndarray) -> dict:
    x = x.astype(np.float64).reshape(len(x), -1)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [int(len(x))]}


def _features_info(fps: float) -> dict:
    info = {k: {"dtype": "float32", "shape": [sum(len(p[2]) for p in parts)],
                "names": [name for p in parts for name in p[2]]} for k, parts in FEATURES.items()}
    info.update({k: {"dtype": d, "shape": [1], "names": None} for k, d in INDEX_FEATURES.items()})
    return info


def _tasks_table(tasks: list[str]) -> pa.Table:
    """``tasks.parquet`` as pandas writes a frame indexed by ``task`` (LeRobot reads it with pandas)."""
    pandas_meta = {"index_columns": ["task"], "column_indexes": [], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def export_lerobot(paths: Iterable[str | Path], out: str | Path, fps: float = 30.0, *, force: bool = False,
                   progress: bool = True, label: str | None = None, outcome: str | None = None) -> dict:
    """Write the LeRobot v3 dataset of the recordings ``paths`` into ``out``; returns its info.json."""
    if not fps > 0:
        raise RecordingError(f"--fps must be > 0, got {fps}")
    out = Path(out)
    if (out / "meta" / "info.json").exists() and not force:
        raise RecordingError(f"{out} already holds a dataset; give --force to overwrite it")
    episodes: list[EpisodeFrames] = []
    for path in tqdm(list(iter_recording_files(paths)), desc="export", unit="file", disable=not progress):
        with Recording(path) as rec:
            episodes += [e for e in recording_episodes(rec, fps, label, outcome) if len(e.t_s)]
    if not episodes:
        raise RecordingError("no kept episode with frames in the given recordings: nothing to export")
    tasks = list(dict.fromkeys(e.task for e in episodes))
    columns: dict[str, list] = {k: [] for k in [*FEATURES, *INDEX_FEATURES]}
    ep_rows: list[dict] = []
    start = 0
    for i, e in enumerate(episodes):
        f = len(e.t_s)
        cols = {"timestamp": e.t_s.astype(np.float32), "frame_index": np.arange(f), "episode_index": np.full(f, i),
                "index": np.arange(start, start + f), "task_index": np.full(f, tasks.index(e.task)), **e.values}
        for k, v in cols.items():
            columns[k].append(v)
        row = {"episode_index": i, "tasks": [e.task], "length": f, "data/chunk_index": 0, "data/file_index": 0,
               "dataset_from_index": start, "dataset_to_index": start + f, "meta/episodes/chunk_index": 0,
               "meta/episodes/file_index": 0, "source_file": e.source, "missing_frames": e.missing}
        for k, v in cols.items():
            for stat, value in _stats(np.asarray(v)).items():
                row[f"stats/{k}/{stat}"] = value
        ep_rows.append(row)
        start += f
    joined = {k: np.concatenate(v) for k, v in columns.items()}
    arrays = {k: pa.FixedSizeListArray.from_arrays(pa.array(joined[k].ravel(), pa.float32()), joined[k].shape[1])
              for k in FEATURES}
    arrays.update({k: pa.array(joined[k], pa.float32() if d == "float32" else pa.int64())
                   for k, d in INDEX_FEATURES.items()})
    for sub in ("data/chunk-000", "meta/episodes/chunk-000"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(arrays), out / DATA_PATH.format(chunk_index=0, file_index=0))
    pq.write_table(pa.Table.from_pylist(ep_rows), out / EPISODES_PATH)
    pq.write_table(_tasks_table(tasks), out / "meta" / "tasks.parquet")
    (out / "meta" / "stats.json").write_text(json.dumps({k: _stats(v) for k, v in joined.items()}, indent=2))
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": "schunk_svh+uhex", "total_episodes": len(episodes),
            "total_frames": start, "total_tasks": len(tasks), "chunks_size": 1000, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": int(fps) if float(fps).is_integer() else fps, "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH, "video_path": None, "features": _features_info(fps)}
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    return info


def run_cli(args) -> int:
    """``exograsp export --format lerobot``."""
    info = export_lerobot(args.sessions, args.out, args.fps, force=args.force, label=args.label, outcome=args.outcome)
    print(f"wrote a LeRobot {info['codebase_version']} dataset to {args.out}: {info['total_episodes']} episodes, "
          f"{info['total_frames']} frames at {info['fps']} fps, {info['total_tasks']} tasks")
    return 0
