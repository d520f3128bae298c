"""Replay a recording in Rerun, streamed chunk by chunk through ``recordings.view.View``.

The recording is read in log-time order (``Recording.messages``) and every message is fed to
the same ``View`` as the live view uses, so what is drawn is defined in one place
(``recordings/view.py`` lists the entities). Memory stays flat: the reader holds one MCAP
chunk and the view a bounded number of buffered rows (``View``: ``entity_rows`` per entity,
``chunk_rows`` in all). ``start``/``end`` replay part of
the recording: seconds from its first message (``"12.5"``) or an episode index (``"e2"``:
that episode's start for ``start``, its stop for ``end``). Timeline ``session_time`` stays
seconds from the recording's first message either way.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from urllib.parse import quote

from tqdm import tqdm

from recordings.errors import RecordingError
from recordings.mcap_writer import URDF_ATTACHMENT, ensure_new_output
from recordings.reader import Recording
from recordings.operator_view import OperatorHand
from recordings.view import VIEW_TOPICS, View
from teleop.bus import topics as T

log = logging.getLogger(__name__)

WEB_PORT = 9090


def resolve_time(rec: Recording, value: str | float | None, *, end: bool) -> int | None:
    """``value`` (seconds from the first message, or ``e<N>``: episode N) → log time [ns]."""
    if value is None:
        return None
    text = str(value).strip()
    if text[:1].lower() == "e":
        try:
            index = int(text[1:])
        except ValueError:
            raise RecordingError(f"--{'end' if end else 'start'} {text!r}: expected seconds (12.5) "
                                 "or an episode index (e2)") from None
        episodes = {ep.index: ep for ep in rec.episodes()}
        if index not in episodes:
            raise RecordingError(f"{rec.path}: no episode {index}; episodes: {sorted(episodes) or 'none'}")
        ep = episodes[index]
        return (ep.stop_ns if ep.stop_ns is not None else rec.end_ns) + 1 if end else ep.start_ns
    try:
        t_s = float(text)
    except ValueError:
        raise RecordingError(f"--{'end' if end else 'start'} {text!r}: expected seconds (12.5) "
                             "or an episode index (e2)") from None
    return rec.start_ns + int(round(t_s * 1e9))


def log_recording(rec: Recording, stream, progress: bool = False, start=None, end=None,
                  rate_hz: float | None = None, chunk_rows: int = 400_000, entity_rows: int = 8192) -> dict:
    """Stream ``rec`` (optionally its ``[start, end)`` part) to the Rerun ``stream``; returns a
    summary: the entities drawn, hand joints animated, messages fed, episodes."""
    start_ns, end_ns = resolve_time(rec, start, end=False), resolve_time(rec, end, end=True)
    if start_ns is not None and end_ns is not None and end_ns <= start_ns:
        raise RecordingError(f"--end must come after --start (got {start} .. {end})")
    urdf = rec.attachments().get(URDF_ATTACHMENT)
    if urdf is None:
        log.warning("%s has no %s attachment: replay without the hand model", rec.path, URDF_ATTACHMENT)
    try:
        view = View(stream, start_ns=rec.start_ns, urdf=urdf, object_params=rec.metadata_values("object"),
                    rate_hz=rate_hz, chunk_rows=chunk_rows, entity_rows=entity_rows,
                    operator=OperatorHand(stream) if T.EXO_JOINT_STATES in rec.channels else None)
    except RecordingError:
        raise
    except Exception as exc:
        raise RecordingError(f"{rec.path}: the {URDF_ATTACHMENT} attachment is not a usable URDF: {exc}") from exc
    wanted = [t for t in VIEW_TOPICS if t in rec.channels]
    fed, total = 0, sum(rec.message_counts.get(t, 0) for t in wanted)
    for raw in tqdm(rec.raw_messages(wanted, start_ns, end_ns), total=total, desc="replay", unit="msg",
                    disable=None if progress else True, leave=False):
        if view.wants(raw.topic, raw.log_time_ns):  # decimation first: only what is drawn is decoded
            view.feed(raw.topic, raw.log_time_ns, rec.decode(raw))
            fed += 1
    view.flush()
    joints = sorted(e.removeprefix("hand/joint_transforms/") for e in view.entities
                    if e.startswith("hand/joint_transforms/"))
    return {"entities": sorted(view.entities), "joints_animated": joints, "messages": fed,
            "episodes": len(rec.episodes())}


def check_display(environ=None) -> None:
    """``RecordingError`` when a spawned viewer could not open a window: on Linux without
    ``DISPLAY`` or ``WAYLAND_DISPLAY`` it would wait forever for a viewer that never starts."""
    env = os.environ if environ is None else environ
    if sys.platform.startswith("linux") and not (env.get("DISPLAY") or env.get("WAYLAND_DISPLAY")):
        raise RecordingError("no display (neither DISPLAY nor WAYLAND_DISPLAY is set) to open the Rerun viewer: "
                             "use --save OUT.rrd to write a file, or --serve to view it in a browser")


def replay(path: str | Path, save: str | Path | None = None, serve: bool = False, *, force: bool = False,
           progress: bool = False, start=None, end=None, rate_hz: float | None = None) -> dict:
    """Replay ``path``: into ``save`` (.rrd), else served to a browser (``serve``: the
    summary's ``viewer_url``; the server lives as long as this process), else a spawned
    viewer. Returns the summary of ``log_recording``."""
    import rerun as rr

    if save is None and not serve:
        check_display()
    if save is not None:
        ensure_new_output(Path(save), force)  # before the recording is read: a clear error, nothing written
    with Recording(path) as rec:
        stream = rr.RecordingStream("exograsp_replay", recording_id=rec.session_id)
        if save is not None:
            stream.save(ensure_new_output(Path(save), force))
        elif serve:
            grpc_url = stream.serve_grpc()
            rr.serve_web_viewer(web_port=WEB_PORT, connect_to=grpc_url, open_browser=False)
            viewer_url = f"http://127.0.0.1:{WEB_PORT}/?url={quote(grpc_url, safe='')}"
        else:
            stream.spawn()
        try:
            summary = log_recording(rec, stream, progress, start, end, rate_hz)
        except BaseException:
            if save is not None:
                stream.disconnect()
                Path(save).unlink(missing_ok=True)
            raise
        if serve and save is None:
            summary["viewer_url"] = viewer_url
        stream.flush()
        if save is not None:
            stream.disconnect()
    return summary


def run_cli(args) -> int:
    """``exograsp replay``: replay, print what was drawn, and with ``--serve`` keep serving."""
    summary = replay(args.file, save=args.save, serve=args.serve, force=args.force, progress=True,
                     start=args.start, end=args.end, rate_hz=args.rate_hz)
    where = args.save or ("the web viewer" if args.serve else "the Rerun viewer")
    print(f"replayed {args.file} to {where}: {summary['messages']} messages, {len(summary['entities'])} entities, "
          f"{len(summary['joints_animated'])} hand joints animated, {summary['episodes']} episodes")
    if args.serve:
        print(f"open {summary['viewer_url']} in a browser; Ctrl-C to stop serving", flush=True)
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0
