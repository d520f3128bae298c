"""CLI of the recordings package: ``record``, ``replay``, ``export`` and ``recordings ...``.

Every handler turns a ``RecordingError`` (or a ``TeleopError`` from bad bus settings) into a
one-line ``error:`` message and exit code 1.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

from recordings import listing_cli
from recordings.play import add_play_parser
from recordings.rewrite import add_rewrite_parsers

#: ``exograsp record`` hands the GIL over every 0.2 ms (CPython's default: 5 ms): the intake
#: thread stamps each sample's receive time as it wakes, and the writer thread's Python would
#: otherwise delay that stamp by up to the whole interval (longest error of a played file's
#: timing 8.3-8.6 -> 3.2-4.9 ms, ``benchmarks/play_timing.py --cases record``).
INTAKE_SWITCH_INTERVAL_S = 2e-4


def _handler(func):
    @functools.wraps(func)
    def run(args: argparse.Namespace) -> int:
        from recordings.errors import RecordingError
        from teleop.errors import TeleopError

        try:
            return int(func(args) or 0)
        except (RecordingError, TeleopError) as exc:  # TeleopError: bad bus settings
            print(f"error: {exc}", file=sys.stderr)
            return 1

    return run


def register(subparsers) -> None:
    from teleop.bus import add_bus_arguments

    p = subparsers.add_parser(
        "record", help="record every exograsp topic of the bus into DIR/<session-id>.mcap",
        description="Subscribe to exograsp/** and write every message, bytes unchanged, into a chunked, "
        "zstd-compressed MCAP (ROS 2 profile) until Ctrl-C, SIGTERM or --duration. Prints per-topic counts.",
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="folder for the recording")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--metadata", type=Path, metavar="FILE.toml",
                   help="session metadata: each TOML table (operator, calibration, object, ...) becomes one record")
    p.add_argument("--urdf", type=Path, metavar="FILE.urdf", help="hand URDF to attach (needed to replay the hand)")
    p.add_argument("--session-id", default=None, help="session id (default: UTC time + random suffix)")
    p.add_argument("--config", type=Path, metavar="FILE.toml",
                   help="recorder settings: a [recorder] table of RecorderConfig fields (options below override)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default=None, help="default zstd")
    p.add_argument("--flush-period", type=float, default=None, metavar="S",
                   help="close a chunk at least every S seconds: what a crash can lose (default 0.25)")
    p.add_argument("--fsync", action="store_true", default=None, help="fsync at every flush (survives power loss)")
    p.add_argument("--force", action="store_true", help="overwrite an existing file of the same name")
    add_bus_arguments(p)
    p.set_defaults(func=_handler(_record))

    p = subparsers.add_parser(
        "replay", help="replay a recording in Rerun (hand model, plots, episode markers)",
        description="Log a recording to Rerun: the SVH animated from its recorded joints, object and wrist "
        "poses, currents, torques, passivity energies, loop timing and episode markers.",
    )
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--save", type=Path, metavar="OUT.rrd", help="write an .rrd file instead of opening a viewer")
    p.add_argument("--serve", action="store_true", help="serve to a web browser instead of spawning the viewer")
    p.add_argument("--force", action="store_true", help="overwrite an existing --save file")
    p.add_argument("--start", default=None, metavar="S|eN",
                   help="replay from S seconds after the first message, or from episode N's start (e.g. e2)")
    p.add_argument("--end", default=None, metavar="S|eN",
                   help="replay until S seconds after the first message, or until episode N's stop")
    p.add_argument("--rate-hz", type=float, default=None, metavar="HZ",
                   help="decimate each topic to at most HZ (default: every message)")
    p.set_defaults(func=_handler(_replay))

    p = subparsers.add_parser(
        "export", help="export the stable grasps of sessions as a Parquet demonstration set",
        description="One row per marked stable grasp of every kept episode: SVH joints and channels, "
        "currents, operator joints, object, label. Writes DIR/demonstrations.parquet and DIR/DATASET.md.",
    )
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION", help="recording files or folders of them")
    p.add_argument("--out", required=True, type=Path, metavar="DIR",
                   help="folder for the demonstration set: demonstrations.parquet and its card DATASET.md")
    p.add_argument("--label", default=None, help="only episodes with this Feix label")
    p.add_argument("--outcome", default=None, help="only episodes with this outcome (e.g. success)")
    p.add_argument("--max-age", type=float, default=0.1, metavar="S",
                   help="refuse marks whose newest hand state is older than S seconds (default 0.1)")
    p.add_argument("--force", action="store_true", help="overwrite an existing export in DIR")
    p.add_argument("--format", choices=("grasps", "lerobot"), default="grasps",
                   help="grasps: one Parquet row per stable grasp (default); lerobot: a LeRobot v3 dataset of "
                        "whole episodes (docs/recordings.md)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of --format lerobot (default 30)")
    p.add_argument("--strict", action="store_true",
                   help="abort on the first recording that cannot be exported (default: report it and skip it)")
    p.set_defaults(func=_handler(_export))

    rec = subparsers.add_parser("recordings", help="list, inspect, label, trim, repair, play, filter, merge and split recordings")
    sub = rec.add_subparsers(dest="recordings_command", metavar="ACTION", required=True)
    p = sub.add_parser("ls", help="list the sessions of a folder with their episodes")
    p.add_argument("dir", type=Path, metavar="DIR")
    p.set_defaults(func=_handler(listing_cli.ls))
    p = sub.add_parser("info", help="topics, counts, metadata, attachments and episodes of a recording")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.set_defaults(func=_handler(listing_cli.info))
    p = sub.add_parser("label", help="set the Feix taxonomy label of an episode (kept in a sidecar)")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("episode", type=int, metavar="EPISODE", help="episode index (see 'recordings info')")
    p.add_argument("label", metavar="LABEL")
    p.set_defaults(func=_handler(_label))
    p = sub.add_parser("trim", help="change an episode's start/stop (kept in a sidecar; the recording is untouched)")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("episode", type=int, metavar="EPISODE")
    p.add_argument("--start", type=float, default=None, metavar="S", help="new start, s from the recording start")
    p.add_argument("--stop", type=float, default=None, metavar="S", help="new stop, s from the recording start")
    p.set_defaults(func=_handler(_trim))
    p = sub.add_parser("outcome", help="set the outcome of an episode (kept in a sidecar)")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("episode", type=int, metavar="EPISODE")
    p.add_argument("outcome", metavar="OUTCOME", help="success, failure, no_grasp, not_settled, ...")
    p.set_defaults(func=_handler(_outcome))
    p = sub.add_parser("discard", help="discard an episode (or keep it again with --keep; kept in a sidecar)")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("episode", type=int, metavar="EPISODE")
    p.add_argument("--keep", action="store_true", help="undiscard: keep the episode")
    p.set_defaults(func=_handler(_discard))
    p = sub.add_parser("undo", help="undo the newest edit of a recording (one at a time)")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.set_defaults(func=_handler(_undo))
    from recordings.keys import KEY_HELP

    p = sub.add_parser("keys", help="operator keys in this terminal → session events on the bus",
                       description=f"Read single key presses and publish session events: {KEY_HELP}. q quits.")
    p.add_argument("--label", default="", help="Feix taxonomy label of the episodes started here")
    add_bus_arguments(p)
    p.set_defaults(func=_handler(_keys))
    add_play_parser(sub, _handler)
    add_rewrite_parsers(sub, _handler)
    p = sub.add_parser("repair", help="recover a truncated recording into a new valid file")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--out", type=Path, default=None, help="output (default FILE.repaired.mcap; never FILE itself)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.set_defaults(func=_handler(_repair))


def _load_metadata(path: Path | None) -> dict:
    from hardware.config import read_toml_table
    from recordings.errors import RecordingError

    if path is None:
        return {}
    data = read_toml_table(path, what="metadata", error=RecordingError)
    bad = [k for k, v in data.items() if not isinstance(v, dict)]
    if bad:
        raise RecordingError(f"{path}: metadata must be TOML tables ([operator], [object], ...); not tables: {bad}")
    return data


def _record(args: argparse.Namespace) -> int:
    import signal
    import threading
    from dataclasses import replace

    from tqdm import tqdm

    from recordings.errors import RecordingError
    from recordings.recorder import Recorder, RecorderConfig, new_session_id
    from teleop.bus import ZenohBus, bus_config_from_args, codec, topics
    from teleop.bus.handshake import Announcer

    from recordings.labels import check_seconds, check_session_id

    session_id = check_session_id(args.session_id) if args.session_id else new_session_id()
    check_seconds(args.duration, "--duration", positive=True)
    check_seconds(args.flush_period, "--flush-period", positive=True)
    if args.out.exists() and not args.out.is_dir():
        raise RecordingError(f"--out {args.out}: exists and is not a folder; give the folder for the recording")
    path = args.out / f"{session_id}.mcap"
    metadata = _load_metadata(args.metadata)
    config = RecorderConfig.from_toml(args.config) if args.config else RecorderConfig()
    overrides = {"compression": args.compression, "flush_period_s": args.flush_period, "fsync": args.fsync}
    config = replace(config, **{k: v for k, v in overrides.items() if v is not None})
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    sys.setswitchinterval(INTAKE_SWITCH_INTERVAL_S)
    with ZenohBus(bus_config_from_args(args, identity="recorder"), stamp_arrivals=True) as bus:
        recorder = Recorder(bus, path, metadata, urdf=args.urdf, session_id=session_id,
                            config=config, force=args.force)
        # subscribed: say so on the bus until a session acknowledges it, with the nodes whose
        # READY reached us (their data reaches us too: the session starts them only then)
        heard: set[str] = set()
        bus.subscribe(topics.READY, lambda key, payload: heard.add(str(codec.json_from_payload(payload).get("node"))))
        announcer = Announcer(bus, "recorder", lambda: {"heard": sorted(heard),
                                                        "seen": {k: c.received for k, c in recorder.stats().items()}})
        print(f"recording to {path} (Ctrl-C to stop)", flush=True)
        t0 = time.monotonic()
        with tqdm(total=args.duration, unit="s", desc="record", disable=True if args.duration is None else None) as bar:
            while not stop.wait(0.5):
                elapsed = time.monotonic() - t0
                bar.n = round(min(elapsed, args.duration or elapsed), 1)
                bar.set_postfix(messages=sum(c.written for c in recorder.stats().values()))
                if args.duration is not None and elapsed >= args.duration:
                    break
                if recorder.error is not None:
                    print(f"error: the recorder stopped writing: {recorder.error}", file=sys.stderr)
                    break
        announcer.close()
        stats = recorder.close()
    print(f"{path}:")
    print(f"  {'topic':<34} {'received':>9} {'written':>9} {'dropped':>9} {'rejected':>9}")
    for topic, c in stats.items():
        print(f"  {topic:<34} {c.received:9d} {c.written:9d} {c.dropped:9d} {c.rejected:9d}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from recordings.replay import run_cli

    return run_cli(args)


def _export(args: argparse.Namespace) -> int:
    import pyarrow.parquet as pq

    from recordings.export import ExportFilter, export

    if args.format == "lerobot":
        from recordings.lerobot_export import run_cli

        return run_cli(args)
    skipped: list[str] = []
    path = export(args.sessions, args.out, ExportFilter(args.label, args.outcome, args.max_age), force=args.force,
                  strict=args.strict, skipped=skipped)
    for error in skipped:
        print(f"warning: skipped: {error}", file=sys.stderr)
    print(f"wrote {pq.read_metadata(path).num_rows} stable grasps to {path} (card: {path.parent / 'DATASET.md'})")
    return 0


def _label(args: argparse.Namespace) -> int:
    from recordings.episodes import label_episode, sidecar_path
    from recordings.reader import Recording

    with Recording(args.file) as rec:
        label_episode(rec, args.episode, args.label)
    print(f"episode {args.episode} labelled {args.label!r} (edit stored in {sidecar_path(args.file)})")
    return 0


def _trim(args: argparse.Namespace) -> int:
    from recordings.episodes import sidecar_path, trim_episode
    from recordings.reader import Recording

    with Recording(args.file) as rec:
        trim_episode(rec, args.episode, args.start, args.stop)
    print(f"episode {args.episode} trimmed (edit stored in {sidecar_path(args.file)})")
    return 0


def _outcome(args: argparse.Namespace) -> int:
    from recordings.episodes import set_outcome
    from recordings.reader import Recording

    with Recording(args.file) as rec:
        edit = set_outcome(rec, args.episode, args.outcome)
    print(f"episode {args.episode}: outcome {edit['outcome']}")
    return 0


def _discard(args: argparse.Namespace) -> int:
    from recordings.episodes import set_discarded
    from recordings.reader import Recording

    with Recording(args.file) as rec:
        set_discarded(rec, args.episode, not args.keep)
    print(f"episode {args.episode}: {'kept' if args.keep else 'discarded'}")
    return 0


def _undo(args: argparse.Namespace) -> int:
    from recordings.episodes import undo_edit
    from recordings.reader import Recording

    with Recording(args.file) as rec:
        edit = undo_edit(rec)
    values = {k: v for k, v in edit.items() if k not in ("seq", "episode", "op", "session_id", "utc")}
    print(f"undone: {edit['op']} of episode {edit['episode']} {values}")
    return 0


def _keys(args: argparse.Namespace) -> int:
    import threading

    from hardware.clock import WallClock
    from recordings.keys import KEY_HELP, KeyEvents, read_keys
    from teleop.bus import ZenohBus, bus_config_from_args

    from recordings.labels import canonical_label

    label = canonical_label(args.label, "--label") if args.label else ""
    stop = threading.Event()
    with ZenohBus(bus_config_from_args(args, identity="recorder")) as bus:
        keys = KeyEvents(bus, WallClock(), label=label)
        print(f"{KEY_HELP}  q=quit", flush=True)

        def handle(char: str) -> None:
            if char == "q":
                stop.set()
            for event in keys.handle_key(char):
                print(f"  {event['kind']} (episode {event['episode']})", flush=True)

        read_keys(handle, stop)
    return 0


def _repair(args: argparse.Namespace) -> int:
    from recordings.repair import repair

    print(repair(args.file, args.out, force=args.force).summary_line())
    return 0
