"""``exograsp recordings ls`` and ``recordings info``: what recordings hold, as text."""

from __future__ import annotations

import argparse


def _shown(text: str, max_len: int = 60) -> str:
    """``text`` safe for one terminal line: escapes instead of control characters, bounded."""
    safe = text if text.isprintable() else text.encode("unicode_escape").decode("ascii")
    return safe if len(safe) <= max_len else safe[: max_len - 1] + "…"


def _one_line(value) -> str:
    """A metadata value on one line: a multi-line text (the session spec) as its size."""
    text = str(value)
    return f"<{text.count(chr(10)) + 1} lines>" if "\n" in text else text


def _fmt_episode(ep, start_ns: int) -> str:
    stop = "open" if ep.stop_ns is None else f"{(ep.stop_ns - start_ns) * 1e-9:8.3f}"
    flags = (" DISCARDED(" + ep.discard_reason + ")" if ep.discarded else "") + (
        " edited:" + ",".join(ep.edited) if ep.edited else "")
    return (f"  episode {ep.index:3d}  {(ep.start_ns - start_ns) * 1e-9:8.3f} – {stop} s  "
            f"{_shown(ep.outcome):<11} label={_shown(ep.label) or '-':<20} stable marks={len(ep.stable_ns)}{flags}")


def ls(args: argparse.Namespace) -> int:
    """``recordings ls DIR``: each recording of the folder, its episodes."""
    from recordings.errors import RecordingError
    from recordings.export import iter_recording_files
    from recordings.reader import Recording

    if not args.dir.is_dir():
        raise RecordingError(f"{args.dir}: not a folder")
    files = list(iter_recording_files([args.dir]))
    if not files:
        print(f"{args.dir}: no recordings")
    for f in files:
        try:
            with Recording(f) as rec:
                eps = rec.episodes()
                dur = (rec.end_ns - rec.start_ns) * 1e-9
                print(f"{f.name}  session {rec.session_id}  {dur:.1f} s  {sum(rec.message_counts.values())} "
                      f"messages  {len(eps)} episodes")
                for ep in eps:
                    print(_fmt_episode(ep, rec.start_ns))
        except RecordingError as exc:
            print(f"{f.name}  UNREADABLE: {exc}")
    return 0


def info(args: argparse.Namespace) -> int:
    """``recordings info FILE``: topics with counts, gaps, metadata, a full check of the data, attachments, episodes."""
    from recordings.mcap_writer import GAPS_METADATA, RECORDER_STATS_METADATA
    from recordings.reader import Recording

    with Recording(args.file) as rec:
        print(f"{rec.path}: session {rec.session_id}, {(rec.end_ns - rec.start_ns) * 1e-9:.3f} s, "
              f"library {rec.header.library!r}")
        stats = rec.metadata_values(RECORDER_STATS_METADATA)
        print(f"topics:{'':<58}{'messages':>9}{'dropped':>9}{'rejected':>9}")
        for topic, n in rec.message_counts.items():
            c = stats.get(topic, {}) if isinstance(stats.get(topic), dict) else {}
            print(f"  {topic:<34} {rec.channels[topic]:<28}{n:9d}{c.get('dropped', '-'):>9}{c.get('rejected', '-'):>9}")
        for topic in sorted(set(stats) - set(rec.message_counts) - {"stop_log_time_ns", "log_times"}):
            print(f"  {topic:<34} {'(nothing written)':<28}{0:9d}{stats[topic].get('dropped', '-'):>9}"
                  f"{stats[topic].get('rejected', '-'):>9}")
        if isinstance(stats.get("log_times"), dict):
            t = stats["log_times"]
            print(f"  log times: {t.get('arrival', 0)} messages at their arrival in Zenoh, {t.get('intake', 0)} when "
                  "the recorder's intake took them (stamped by their sender's session or a router, or not stamped)")
        if not stats:
            print("  (no recorder_stats record: the recorder did not finish this file)")
        quiet_at_end: dict[str, list[str]] = {}
        for topic, windows in rec.metadata_values(GAPS_METADATA).items():
            inside = [(a, b) for a, b in windows if b <= rec.end_ns]  # after b the topic spoke again
            spans = ", ".join(f"{(a - rec.start_ns) * 1e-9:.3f}-{(b - rec.start_ns) * 1e-9:.3f} s" for a, b in inside)
            if inside:
                print(f"  gap: {_shown(topic)} silent {spans}")
            for a, _ in (w for w in windows if w[1] > rec.end_ns):  # silent until the recorder stopped
                quiet_at_end.setdefault(f"{(a - rec.start_ns) * 1e-9:.2f}", []).append(_shown(topic))
        for since, names in sorted(quiet_at_end.items(), key=lambda kv: float(kv[0])):
            print(f"  quiet from {since} s until the recorder stopped: {', '.join(names)}")
        print("metadata:")
        for name, values in rec.metadata().items():
            if name not in (RECORDER_STATS_METADATA, GAPS_METADATA):
                print(f"  [{_shown(name)}] " + ", ".join(f"{_shown(k)}={_shown(_one_line(v))}" for k, v in values.items()))
        for topic, what in rec.foreign_channels.items():
            print(f"  {_shown(topic):<34} skipped: {what} is not ROS 2 CDR")
        print(f"data: {rec.verify()} messages, every chunk's CRC checked")
        print("attachments: " + (", ".join(f"{k} ({len(v)} B)" for k, v in rec.attachments().items()) or "none"))
        eps = rec.episodes()
        print(f"episodes: {len(eps)}")
        for ep in eps:
            print(_fmt_episode(ep, rec.start_ns))
    return 0
