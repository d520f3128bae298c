"""Episodes (one grasp each) from the session events, and non-destructive edits of them.

Events (``exograsp/session/events``, one JSON object each) build the episodes in order:

- ``episode_start``: opens an episode (label = the event's ``label``: a Feix taxonomy
  name); an episode still open is closed first with outcome ``"interrupted"``.
- ``stable_grasp``: marks the instant of a stable grasp in the open episode (any number).
- ``episode_stop``: closes it with the event's ``outcome`` (``"success"``, ``"failure"``...).
- ``discard`` / ``redo``: the open episode (else the last one) is discarded; an open one is
  closed there. A redo is a discard the operator follows with a new start.

Times are the recorder's receive times (``log_time_ns``), the clock every state message
of the file is stamped with, so an instant selects the states the operator saw.

Edits (``label``, ``trim``, ``outcome``, ``discard``) never touch the recording: they are appended, as MCAP Metadata
records ``exograsp.edit``, to the sidecar ``<stem>.edits.mcap`` beside it (rewritten whole
into a temporary file and renamed, so an edit is all or nothing), and are applied in order
on every read; ``undo_edit`` removes the newest one. Deleting the sidecar restores the
recorded episodes. Every edit is checked first: labels are Feix names (``recordings.labels``),
a trim is a finite window inside the recording that overlaps no other episode, and the stable
marks of an episode are always the recorded ones inside its current window (narrowing then
widening a trim brings them back).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

from mcap.reader import make_reader
from mcap.writer import Writer

from recordings.errors import RecordingError
from recordings.labels import canonical_label, check_outcome, check_seconds

log = logging.getLogger(__name__)

EVENT_KINDS = ("episode_start", "stable_grasp", "episode_stop", "discard", "redo")
EDIT_RECORD = "exograsp.edit"
EDIT_OPS = ("label", "trim", "outcome", "discard")


@dataclass(frozen=True)
class Episode:
    """One grasp. ``index``: position in the session (the id the CLI takes); ``number``:
    the ``episode`` field of the start event; ``stop_ns`` None while never stopped;
    ``stable_ns``: stable-grasp instants inside [start, stop]; ``recorded_stable_ns``: every
    mark the recording has for it (trims select from these)."""

    index: int
    number: int | None
    start_ns: int
    stop_ns: int | None
    outcome: str
    label: str
    stable_ns: tuple[int, ...] = ()
    discarded: bool = False
    discard_reason: str = ""
    edited: tuple[str, ...] = ()
    recorded_stable_ns: tuple[int, ...] = field(default=(), compare=False, repr=False)

    def contains(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns and (self.stop_ns is None or t_ns <= self.stop_ns)


def build_episodes(events: Iterable[dict]) -> list[Episode]:
    """Episodes from events carrying ``kind`` and ``log_time_ns`` (see the module docstring)."""
    done: list[Episode] = []
    current: dict | None = None

    def close(t_ns: int | None, outcome: str, **extra) -> None:
        nonlocal current
        done.append(Episode(index=len(done), stop_ns=t_ns, outcome=outcome, **current,
                            recorded_stable_ns=current["stable_ns"], **extra))
        current = None

    for event in events:
        kind, t_ns = event.get("kind"), int(event["log_time_ns"])
        if kind == "episode_start":
            if current is not None:
                close(t_ns, "interrupted")
            number = event.get("episode")
            current = {
                "number": int(number) if isinstance(number, (int, float)) else None,
                "start_ns": t_ns,
                "label": str(event.get("label", "")),
                "stable_ns": (),
            }
        elif kind == "stable_grasp":
            if current is None:
                log.warning("stable_grasp at %d ns outside an episode: ignored", t_ns)
                continue
            current["stable_ns"] = (*current["stable_ns"], t_ns)
        elif kind == "episode_stop":
            if current is None:
                log.warning("episode_stop at %d ns without an open episode: ignored", t_ns)
                continue
            if event.get("label"):
                current["label"] = str(event["label"])
            close(t_ns, str(event.get("outcome", "unknown")))
        elif kind in ("discard", "redo"):
            if current is not None:
                close(t_ns, "discarded", discarded=True, discard_reason=kind)
            elif done:
                done[-1] = replace(done[-1], discarded=True, discard_reason=kind)
            else:
                log.warning("%s at %d ns before any episode: ignored", kind, t_ns)
    if current is not None:
        close(None, "incomplete")
    return done


# -- edits (sidecar) -------------------------------------------------------------------
def sidecar_path(recording_path: str | Path) -> Path:
    p = Path(recording_path)
    return p.with_name(p.stem + ".edits.mcap")


def read_edits(recording_path: str | Path) -> list[dict]:
    """Every edit in the sidecar, in the order made (``[]`` when there is none)."""
    path = sidecar_path(recording_path)
    if not path.exists():
        return []
    try:
        with open(path, "rb") as f:
            edits = [json.loads(m.metadata["edit"]) for m in make_reader(f).iter_metadata() if m.name == EDIT_RECORD]
    except Exception as exc:
        raise RecordingError(f"{path}: unreadable edits sidecar ({type(exc).__name__}: {exc}); "
                             "move it away to read the recording unedited") from exc
    return sorted(edits, key=lambda e: e["seq"])


def _write_edits(recording_path: Path, edits: list[dict]) -> Path:
    path = sidecar_path(recording_path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="exograsp recordings edits")
        for edit in edits:
            writer.add_metadata(EDIT_RECORD, {"edit": json.dumps(edit, sort_keys=True)})
        writer.finish()
    os.replace(tmp, path)
    return path


def add_edit(recording, episode: int, op: str, **values) -> dict:
    """Append one edit of ``episode`` (``op`` "label" or "trim") to the recording's sidecar."""
    episodes = build_episodes(recording.events())
    if not 0 <= episode < len(episodes):
        raise RecordingError(
            f"{recording.path}: no episode {episode}; the session has {len(episodes)} "
            f"(indices 0..{len(episodes) - 1}; see 'exograsp recordings info {recording.path}')"
        )
    if op not in EDIT_OPS:
        raise RecordingError(f"unknown edit {op!r}; valid: {', '.join(EDIT_OPS)}")
    edits = read_edits(recording.path)
    edit = {
        "seq": len(edits),
        "episode": int(episode),
        "op": op,
        "session_id": recording.session_id,
        "utc": datetime.now(timezone.utc).isoformat(),
        **values,
    }
    _write_edits(recording.path, [*edits, edit])
    return edit


def apply_edits(episodes: list[Episode], edits: Iterable[dict]) -> list[Episode]:
    """Episodes with the edits applied in order; a trim keeps the recorded marks inside its window."""
    out = list(episodes)
    for edit in edits:
        i, op = edit.get("episode"), edit.get("op")
        if not isinstance(i, int) or not 0 <= i < len(out) or op not in EDIT_OPS:
            log.warning("edit %s (%s of episode %s) does not apply to this recording: ignored", edit.get("seq"), op, i)
            continue
        ep = out[i]
        edited = tuple(dict.fromkeys((*ep.edited, op)))
        if op == "label":
            ep = replace(ep, label=str(edit["label"]), edited=edited)
        elif op == "outcome":
            ep = replace(ep, outcome=str(edit["outcome"]), edited=edited)
        elif op == "discard":
            keep = not edit.get("discarded", True)
            ep = replace(ep, discarded=not keep, discard_reason="" if keep else "edit", edited=edited)
        else:
            start = ep.start_ns if edit.get("start_ns") is None else int(edit["start_ns"])
            stop = ep.stop_ns if edit.get("stop_ns") is None else int(edit["stop_ns"])
            ep = replace(ep, start_ns=start, stop_ns=stop, edited=edited)
            ep = replace(ep, stable_ns=tuple(t for t in ep.recorded_stable_ns if ep.contains(t)))
        out[i] = ep
    return out


def load_episodes(recording, events: list[dict] | None = None) -> list[Episode]:
    """The episodes of a ``recordings.reader.Recording`` with its sidecar edits applied;
    ``events``: its ``events()`` when the caller has read them already."""
    events = recording.events() if events is None else events
    return apply_edits(build_episodes(events), read_edits(recording.path))


def label_episode(recording, episode: int, label: str) -> dict:
    """Set the label of ``episode`` to a Feix label (name, label or id; stored canonical)."""
    return add_edit(recording, episode, "label", label=canonical_label(label))


def set_outcome(recording, episode: int, outcome: str) -> dict:
    return add_edit(recording, episode, "outcome", outcome=check_outcome(outcome))


def set_discarded(recording, episode: int, discarded: bool = True) -> dict:
    return add_edit(recording, episode, "discard", discarded=bool(discarded))


def undo_edit(recording) -> dict:
    """Remove the newest edit of the recording's sidecar and return it."""
    edits = read_edits(recording.path)
    if not edits:
        raise RecordingError(f"{recording.path}: no edits to undo")
    _write_edits(recording.path, edits[:-1])
    return edits[-1]


def trim_episode(recording, episode: int, start_s: float | None = None, stop_s: float | None = None) -> dict:
    """Trim ``episode`` to [start_s, stop_s], seconds from the recording's first message.

    The new window (with the side not given kept) must lie inside the recording, have its
    stop after its start, and overlap no other episode."""
    if start_s is None and stop_s is None:
        raise RecordingError("trim needs --start and/or --stop (seconds from the start of the recording)")
    check_seconds(start_s, "trim --start", nonnegative=True)
    check_seconds(stop_s, "trim --stop", nonnegative=True)
    episodes = load_episodes(recording)
    if not 0 <= episode < len(episodes):
        return add_edit(recording, episode, "trim")  # names the valid indices
    to_ns = lambda s: None if s is None else recording.start_ns + int(round(s * 1e9))  # noqa: E731
    to_s = lambda t: (t - recording.start_ns) * 1e-9  # noqa: E731
    ep = episodes[episode]
    start_ns = ep.start_ns if start_s is None else to_ns(start_s)
    stop_ns = (ep.stop_ns if ep.stop_ns is not None else recording.end_ns) if stop_s is None else to_ns(stop_s)
    length_s = to_s(recording.end_ns)
    if stop_ns <= start_ns:
        raise RecordingError(f"trim: the stop ({to_s(stop_ns):.3f} s) must be after the start "
                             f"({to_s(start_ns):.3f} s); give both --start and --stop to move the whole window")
    if not (recording.start_ns <= start_ns and stop_ns <= recording.end_ns):
        raise RecordingError(f"trim: the window {to_s(start_ns):.3f}-{to_s(stop_ns):.3f} s is outside the "
                             f"recording (0-{length_s:.3f} s)")
    for other in episodes:
        o_stop = other.stop_ns if other.stop_ns is not None else recording.end_ns
        if other.index != episode and start_ns < o_stop and other.start_ns < stop_ns:
            raise RecordingError(f"trim: {to_s(start_ns):.3f}-{to_s(stop_ns):.3f} s overlaps episode {other.index} "
                                 f"({to_s(other.start_ns):.3f}-{to_s(o_stop):.3f} s)")
    return add_edit(recording, episode, "trim", start_ns=to_ns(start_s), stop_ns=to_ns(stop_s))
