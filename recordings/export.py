"""Export the demonstration set: one Parquet row per marked stable grasp.

For every stable-grasp mark of every kept episode (not discarded; optional label and
outcome filters) the newest message received at or before the mark is taken on each state
topic; marks whose hand states are older than ``max_age_s`` are refused. ``COLUMNS`` lists
the columns (the dataset card repeats them); joint names and units are in the Parquet
schema metadata too.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence


from recordings.errors import RecordingError
from recordings.labels import canonical_label, check_outcome, check_seconds, label_key
from recordings.mcap_writer import ensure_new_output
from recordings.reader import Recording, is_sidecar
from teleop.bus import codec, topics
from tqdm import tqdm

log = logging.getLogger(__name__)

PARQUET_NAME = "demonstrations.parquet"
CARD_NAME = "DATASET.md"

#: (column, type, meaning) of the Parquet file.
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("session_id", "string", "the recording's session id"),
    ("source_file", "string", "recording file name"),
    ("episode", "int32", "episode index in the session (as `exograsp recordings info` lists it)"),
    ("episode_number", "int32, null", "the `episode` field of its start event"),
    ("mark", "int32", "index of this stable-grasp mark within the episode"),
    ("label", "string", "Feix taxonomy label (after edits)"),
    ("outcome", "string", "episode outcome (success, failure, ...)"),
    ("t_s", "float64", "mark time, seconds from the recording's first message"),
    ("log_time_ns", "int64", "mark time on the recorder clock [ns]"),
    ("hand_q_rad", "list<float64>[20]", "SVH joint positions [rad] (hand_joint_names)"),
    ("hand_tau_nm", "list<float64>[20]", "SVH joint torque estimates [N m]"),
    ("channel_q_rad", "list<float64>[9]", "SVH channel positions [rad] (channel_names)"),
    ("channel_current_a", "list<float64>[9]", "SVH motor currents [A] (the contact currents)"),
    ("operator_q_rad", "list<float64>[14], null", "U-HEx operator joints [rad] (operator_joint_names)"),
    ("object_pos_m", "list<float64>[3], null", "object position in the world frame [m]"),
    ("object_quat_wxyz", "list<float64>[4], null", "object orientation, w x y z"),
    ("object_name", "string", "`name` of the recording's `object` metadata"),
    ("object_params", "string", "JSON of the other `object` metadata entries"),
    ("hand_state_age_s", "float64", "mark time minus the hand state's receive time [s]"),
)


@dataclass(frozen=True)
class ExportFilter:
    """label: keep only this Feix label (None: all); outcome: only this outcome (None: all);
    max_age_s: refuse a mark whose newest hand state is older than this (0.1 s)."""

    label: str | None = None
    outcome: str | None = None
    max_age_s: float = 0.1

    def __post_init__(self) -> None:
        if self.label is not None:
            object.__setattr__(self, "label", canonical_label(self.label, "--label"))
        if self.outcome is not None:
            check_outcome(self.outcome, "--outcome")
        check_seconds(self.max_age_s, "--max-age", nonnegative=True)


def rows_of(rec: Recording, flt: ExportFilter = ExportFilter()) -> tuple[list[dict], dict[str, list[str]]]:
    """The rows of one recording and the joint names of each list column."""
    for needed in (topics.HAND_JOINT_STATES, topics.HAND_CHANNEL_STATES):
        if needed not in rec.channels:
            raise RecordingError(f"{rec.path}: cannot export: topic {needed} was not recorded")
    obj = rec.metadata_values("object")
    object_name = str(obj.pop("name", obj.pop("id", "")))
    object_params = json.dumps(obj, sort_keys=True, default=str)
    window_ns = int(max(flt.max_age_s, 1.0) * 1e9)
    names: dict[str, list[str]] = {}
    rows = []
    for ep in rec.episodes():
        if ep.discarded or (flt.label and label_key(ep.label) != flt.label) or (flt.outcome and ep.outcome != flt.outcome):
            continue
        for k, t_ns in enumerate(ep.stable_ns):
            hand = rec.latest(topics.HAND_JOINT_STATES, t_ns, window_ns)
            chan = rec.latest(topics.HAND_CHANNEL_STATES, t_ns, window_ns)
            if hand is None or chan is None or (t_ns - min(hand[0], chan[0])) * 1e-9 > flt.max_age_s:
                raise RecordingError(
                    f"{rec.path}: episode {ep.index} mark {k} at {(t_ns - rec.start_ns) * 1e-9:.3f} s has no hand "
                    f"state within {flt.max_age_s} s before it; the hand topics stopped or the mark is misplaced"
                )
            h, c = codec.joint_state_arrays(hand[1]), codec.joint_state_arrays(chan[1])
            names.setdefault("hand_q_rad", list(h.names))
            names.setdefault("channel_q_rad", list(c.names))
            row = {
                "session_id": rec.session_id,
                "source_file": rec.path.name,
                "episode": ep.index,
                "episode_number": ep.number,
                "mark": k,
                "label": ep.label,
                "outcome": ep.outcome,
                "t_s": (t_ns - rec.start_ns) * 1e-9,
                "log_time_ns": int(t_ns),
                "hand_q_rad": h.position.tolist(),
                "hand_tau_nm": h.effort.tolist(),
                "channel_q_rad": c.position.tolist(),
                "channel_current_a": c.effort.tolist(),
                "operator_q_rad": None,
                "object_pos_m": None,
                "object_quat_wxyz": None,
                "object_name": object_name,
                "object_params": object_params,
                "hand_state_age_s": (t_ns - hand[0]) * 1e-9,
            }
            exo = rec.latest(topics.EXO_JOINT_STATES, t_ns, window_ns)
            if exo is not None:
                e = codec.joint_state_arrays(exo[1])
                names.setdefault("operator_q_rad", list(e.names))
                row["operator_q_rad"] = e.position.tolist()
            pose = rec.latest(topics.OBJECT_POSE, t_ns, window_ns)
            if pose is not None:
                pos, quat, _ = codec.pose_arrays(pose[1])
                row["object_pos_m"], row["object_quat_wxyz"] = pos.tolist(), quat.tolist()
            rows.append(row)
    return rows, names


def _schema(names: dict[str, list[str]]):
    import pyarrow as pa

    def fixed(n: int):
        return pa.list_(pa.float64(), n)

    sizes = {k: len(v) for k, v in names.items()}
    fields = [
        ("session_id", pa.string()), ("source_file", pa.string()), ("episode", pa.int32()),
        ("episode_number", pa.int32()), ("mark", pa.int32()), ("label", pa.string()), ("outcome", pa.string()),
        ("t_s", pa.float64()), ("log_time_ns", pa.int64()),
        ("hand_q_rad", fixed(sizes.get("hand_q_rad", 20))), ("hand_tau_nm", fixed(sizes.get("hand_q_rad", 20))),
        ("channel_q_rad", fixed(sizes.get("channel_q_rad", 9))),
        ("channel_current_a", fixed(sizes.get("channel_q_rad", 9))),
        ("operator_q_rad", fixed(sizes.get("operator_q_rad", 14))),
        ("object_pos_m", fixed(3)), ("object_quat_wxyz", fixed(4)),
        ("object_name", pa.string()), ("object_params", pa.string()), ("hand_state_age_s", pa.float64()),
    ]
    meta = {
        "exograsp.hand_joint_names": json.dumps(names.get("hand_q_rad", [])),
        "exograsp.channel_names": json.dumps(names.get("channel_q_rad", [])),
        "exograsp.operator_joint_names": json.dumps(names.get("operator_q_rad", [])),
        "exograsp.units": json.dumps({"hand_q_rad": "rad", "hand_tau_nm": "N m", "channel_q_rad": "rad",
                                      "channel_current_a": "A", "operator_q_rad": "rad", "object_pos_m": "m",
                                      "t_s": "s", "log_time_ns": "ns"}),
    }
    return pa.schema(fields, metadata=meta)


def export(
    sessions: Sequence[str | Path],
    out_dir: str | Path,
    flt: ExportFilter = ExportFilter(),
    *,
    force: bool = False,
    progress: bool = True,
    strict: bool = False,
    skipped: list[str] | None = None,
) -> Path:
    """Write ``out_dir/demonstrations.parquet`` and ``out_dir/DATASET.md``; returns the Parquet path.

    ``sessions``: recording files, or folders searched for ``*.mcap`` recordings (edit
    sidecars ``*.edits.mcap`` are never taken for recordings). A recording that cannot be
    exported is reported (logged, and its one-line error appended to ``skipped``) and left
    out; ``strict``: raise on the first one instead. Nothing is written unless at least one
    recording exports; both files are written to temporaries and renamed.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = list(iter_recording_files(sessions))
    if not files:
        raise RecordingError(f"no .mcap recordings in {', '.join(map(str, sessions))}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise RecordingError(f"--out {out_dir}: exists and is not a folder; give a folder for the export")
    parquet, card = out_dir / PARQUET_NAME, out_dir / CARD_NAME
    try:
        ensure_new_output(parquet, force)
        ensure_new_output(card, force)
    except RecordingError:
        raise
    except OSError as exc:
        raise RecordingError(f"--out {out_dir}: cannot create the folder: {exc.strerror or exc}") from None
    if not os.access(out_dir, os.W_OK):
        raise RecordingError(f"--out {out_dir}: the folder is not writable")
    skipped = [] if skipped is None else skipped
    rows, names, per_file = [], {}, []
    for path in tqdm(files, desc="export", unit="session", disable=None if progress else True):
        try:
            with Recording(path) as rec:
                rec.verify()  # every chunk's CRC: a damaged file is reported, not half-exported
                r, n = rows_of(rec, flt)
            for key, v in n.items():
                if names.get(key, v) != v:
                    raise RecordingError(f"{path}: {key} joint names differ from the other sessions'; "
                                         "export them apart")
        except RecordingError as exc:
            if strict:
                raise
            log.warning("skipping %s: %s", path, exc)
            skipped.append(str(exc))
            continue
        for key, v in n.items():
            names.setdefault(key, v)
        rows += r
        per_file.append((path.name, len(r)))
    if not per_file:
        raise RecordingError(skipped[0] if len(skipped) == 1 else
                             f"none of the {len(files)} recordings exports; first error: {skipped[0]}")
    schema = _schema(names)
    table = pa.Table.from_pylist(rows, schema=schema)
    tmp_parquet, tmp_card = parquet.with_name(parquet.name + ".tmp"), card.with_name(card.name + ".tmp")
    try:
        pq.write_table(table, tmp_parquet)
        tmp_card.write_text(dataset_card(table, names, per_file, flt, skipped))
        os.replace(tmp_parquet, parquet)
        os.replace(tmp_card, card)
    except OSError as exc:
        for tmp in (tmp_parquet, tmp_card):
            tmp.unlink(missing_ok=True)
        raise RecordingError(f"--out {out_dir}: cannot write the export: {exc.strerror or exc}") from None
    return parquet


def iter_recording_files(paths: Iterable[str | Path]) -> Iterable[Path]:
    """Recording files among ``paths`` (folders: their ``*.mcap`` except edit sidecars), sorted."""
    for p in map(Path, paths):
        if p.is_dir():
            yield from sorted(f for f in p.glob("*.mcap") if not is_sidecar(f))
        elif is_sidecar(p):  # a shell glob (sessions/*.mcap) also picks up the sidecars
            log.info("%s: an edits sidecar, not a recording: skipped", p)
        else:
            yield p


def dataset_card(table, names: dict[str, list[str]], per_file: list[tuple[str, int]], flt: ExportFilter,
                 skipped: Sequence[str] = ()) -> str:
    """The ``DATASET.md`` beside the Parquet file: contents, filters, schema, joint names."""
    labels = table.column("label").to_pylist() if table.num_rows else []
    counts = {lab: labels.count(lab) for lab in sorted(set(labels))}
    lines = [
        "# exograsp demonstration set",
        "",
        f"{table.num_rows} stable grasps from {len(per_file)} session(s), exported by `exograsp export` "
        f"(label filter: {flt.label or 'none'}, outcome filter: {flt.outcome or 'none'}; discarded episodes "
        "excluded). One row per stable-grasp mark; the values are the newest recorded states at the mark.",
        "",
        "## Grasps per Feix label",
        "",
        *([f"- `{k}`: {v}" for k, v in counts.items()] or ["- (none)"]),
        "",
        "## Sessions",
        "",
        *[f"- `{name}`: {n} rows" for name, n in per_file],
        *([""] + [f"Skipped (could not be exported): {e}" for e in skipped] if skipped else []),
        "",
        "## Columns",
        "",
        "| column | type | meaning |",
        "|---|---|---|",
        *[f"| `{c}` | {t} | {m} |" for c, t, m in COLUMNS],
        "",
        "## Joint order of the list columns",
        "",
        *[f"- `{k}`: {', '.join(v)}" for k, v in names.items()],
        "",
        "Read it with `pyarrow.parquet.read_table` (or pandas); the names are also in the schema metadata.",
        "",
    ]
    return "\n".join(lines)
