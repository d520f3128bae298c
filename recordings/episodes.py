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

Edits (``label``, ``trim``) never touch the recording: they are appended, as MCAP Metadata
records ``exograsp.edit``, to the sidecar ``<stem>.edits.mcap`` beside it (rewritten whole
into a temporary file and renamed, so an edit is all or nothing), and are applied in order
on every read. Deleting the sidecar restores the recorded episodes.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Iterable

from recordings.errors import RecordingError
from mcap.reader import make_reader
from mcap.writer import Writer

log = logging.getLogger(__name__)

EVENT_KINDS = ("episode_start", "stable_grasp", "episode_stop", "discard", "redo")
EDIT_RECORD = "exograsp.edit"


@dataclass(frozen=True)
class Episode:
    """One grasp. ``index``: position in the session (the id the CLI takes); ``number``:
    the ``episode`` field of the start event; ``stop_ns`` None while never stopped;
    ``stable_ns``: stable-grasp instants inside [start, stop]."""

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

    def contains(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns and (self.stop_ns is None or t_ns <= self.stop_ns)


def build_episodes(events: Iterable[dict]) -> list[Episode]:
    """Episodes from events carrying ``kind`` and ``log_time_ns`` (see the module docstring)."""
    done: list[Episode] = []
    current: dict | None = None

    def close(t_ns: int | None, outcome: str, **extra) -> None:
        nonlocal current
        done.append(Episode(index=len(done), stop_ns=t_ns, outcome=outcome, **current, **extra))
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
    if op not in ("label", "trim"):
        raise RecordingError(f"unknown edit {op!r}; valid: label, trim")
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
    """Episodes with label/trim edits applied in order; trims also drop stable marks outside."""
    out = list(episodes)
    for edit in edits:
        i = edit["episode"]
        if not 0 <= i < len(out):
            log.warning("edit %s names episode %d, which does not exist: ignored", edit.get("seq"), i)
            continue
        ep = out[i]
        if edit["op"] == "label":
            ep = replace(ep, label=str(edit["label"]), edited=tuple(dict.fromkeys((*ep.edited, "label"))))
        elif edit["op"] == "trim":
            start = ep.start_ns if edit.get("start_ns") is None else int(edit["start_ns"])
            stop = ep.stop_ns if edit.get("stop_ns") is None else int(edit["stop_ns"])
            ep = replace(ep, start_ns=start, stop_ns=stop, edited=tuple(dict.fromkeys((*ep.edited, "trim"))))
            ep = replace(ep, stable_ns=tuple(t for t in ep.stable_ns if ep.contains(t)))
        out[i] = ep
    return out


def load_episodes(recording, events: list[dict] | None = None) -> list[Episode]:
    """The episodes of a ``recordings.reader.Recording`` with its sidecar edits applied;
    ``events``: its ``events()`` when the caller has read them already."""
    events = recording.events() if events is None else events
    return apply_edits(build_episodes(events), read_edits(recording.path))


def label_episode(recording, episode: int, label: str) -> dict:
    if not label.strip():
        raise RecordingError("the label must not be empty (a Feix taxonomy name, e.g. 'large_diameter')")
    return add_edit(recording, episode, "label", label=label.strip())


def trim_episode(recording, episode: int, start_s: float | None = None, stop_s: float | None = None) -> dict:
    """Trim ``episode`` to [start_s, stop_s], seconds from the recording's first message."""
    if start_s is None and stop_s is None:
        raise RecordingError("trim needs --start and/or --stop (seconds from the start of the recording)")
    if start_s is not None and stop_s is not None and stop_s <= start_s:
        raise RecordingError(f"trim: --stop ({stop_s} s) must be after --start ({start_s} s)")
    to_ns = lambda s: None if s is None else recording.start_ns + int(round(s * 1e9))  # noqa: E731
    return add_edit(recording, episode, "trim", start_ns=to_ns(start_s), stop_ns=to_ns(stop_s))
