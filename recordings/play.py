"""``exograsp recordings play``: publish a recording back onto the bus with its original timing.

Message ``i`` is put at ``t0 + (log_time_i - log_time_0) / rate`` on the wall clock
(``time.perf_counter``), its payload bytes exactly as recorded, on its topic; ``--loop``
starts over at the end, ``--topics`` plays only those. Publishers are lossless (reliable,
congestion *block*): the loop topics' own QoS (best effort, congestion *drop*, right for
live state where a newer sample supersedes an older one) lost 35-43 % of a played file under
load; blocking only delays the player, whose schedule catches up. ``--topic-qos`` keeps the
topics' QoS (what the live nodes do). The live
view, the recorder or any bus tool then sees the session as it happened.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Sequence

from recordings.errors import RecordingError
from recordings.reader import Recording
from teleop.bus import ZenohBus, bus_config_from_args
from teleop.bus.transport import add_bus_arguments


def play(path: str | Path, bus, *, rate: float = 1.0, loop: bool = False, topics: Sequence[str] | None = None,
         stop=None, lossless: bool = True) -> int:
    """Publish ``path`` on ``bus`` (module docstring); returns the messages put. ``stop()``
    true ends it (checked between messages)."""
    if not rate > 0:
        raise RecordingError(f"--rate must be > 0, got {rate}")
    publishers: dict[str, object] = {}
    sent = 0
    with Recording(path) as rec:
        unknown = [t for t in topics or () if t not in rec.channels]
        if unknown:
            raise RecordingError(f"{rec.path}: topics not recorded: {', '.join(unknown)}; recorded: "
                                 f"{', '.join(rec.channels)}")
        for topic in topics or rec.channels:  # declared before the clock starts: none is declared mid-schedule
            publishers[topic] = bus.publisher(topic, lossless=lossless)
        while True:
            first_ns, t0 = None, time.perf_counter()
            for raw in rec.raw_messages(list(topics) if topics else None):
                if stop is not None and stop():
                    return sent
                if first_ns is None:
                    first_ns = raw.log_time_ns
                due = t0 + (raw.log_time_ns - first_ns) * 1e-9 / rate
                delay = due - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                pub = publishers.get(raw.topic)
                if pub is None:
                    pub = publishers[raw.topic] = bus.publisher(raw.topic, lossless=lossless)
                pub.put(raw.data)
                sent += 1
            if not loop:
                return sent


def add_play_parser(sub, handler) -> None:
    """``recordings play`` on the ``recordings`` subparsers (``handler`` wraps errors)."""
    p = sub.add_parser("play", help="publish a recording onto the bus with its original timing",
                       description="Put every message of FILE back on the bus, payload bytes as recorded, at its "
                       "recorded time (scaled by --rate), so a live view, recorder or tool can be driven from a file.")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed (2 = twice as fast; default 1)")
    p.add_argument("--loop", action="store_true", help="start over at the end (Ctrl-C stops)")
    p.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="play only these topics")
    p.add_argument("--topic-qos", action="store_true",
                   help="publish with each topic's own QoS (loop topics: best effort, congestion drop) instead of "
                        "lossless (reliable, congestion block: the default)")
    add_bus_arguments(p)
    p.set_defaults(func=handler(_play_cli))


def _play_cli(args: argparse.Namespace) -> int:
    with ZenohBus(bus_config_from_args(args)) as bus:
        time.sleep(1.0)  # let subscribers find the new session before the first message
        try:
            sent = play(args.file, bus, rate=args.rate, loop=args.loop, topics=args.topics, lossless=not args.topic_qos)
        except KeyboardInterrupt:
            return 130
    print(f"played {sent} messages of {args.file}")
    return 0
