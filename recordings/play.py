"""``exograsp recordings play``: publish a recording back onto the bus with its original timing.

Message ``i`` is put at ``t0 + (log_time_i - log_time_0) / rate`` on the wall clock
(``time.perf_counter``), its payload bytes exactly as recorded, on its topic; ``--loop``
starts over at the end, ``--topics`` plays only those. Publishers are lossless (reliable,
congestion *block*): the loop topics' own QoS (best effort, congestion *drop*, right for
live state where a newer sample supersedes an older one) lost 35-43 % of a played file under
load; blocking only delays the player, whose schedule catches up. ``--topic-qos`` keeps the
topics' QoS (what the live nodes do). The live
view, the recorder or any bus tool then sees the session as it happened.

Timing (docs/recordings.md, ``benchmarks/play_timing.py``): ``t0`` is taken once the first
message is read; the file is read ahead of the clock only in the idle time before the next
put and not right after a put (``QUIET_S``); each put sleeps, then spins its last ``SPIN_S``; lossless
publishers are batched, not express (``ZenohBus.publisher``); ``--fifo-priority`` plays under
``SCHED_FIFO``.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Sequence

from recordings.errors import RecordingError
from recordings.reader import Recording
from teleop.bus import ZenohBus, bus_config_from_args
from teleop.bus.transport import add_bus_arguments


#: Scheduling constants [s]: spin the last ``SPIN_S`` before a put (a sleep wakes late by up to
#: the timer slack, ~0.1 ms); read up to ``AHEAD_S`` of the file ahead of the clock, only while the
#: next put is further away than the longest read yet (a chunk: ~0.3-0.7 ms) unless fewer than
#: ``MIN_AHEAD_S`` are buffered, and not in the first ``QUIET_S`` after a put (Zenoh's threads are
#: then sending it: a chunk read right after a burst of puts delayed the burst's delivery by 1-2 ms,
#: p99 of a play into ``exograsp record`` 1.44 -> 0.61 ms); hold at most ``MAX_AHEAD`` messages; the
#: GIL switch interval during play (CPython's 5 ms would let another thread of the process delay a
#: put that long).
SPIN_S, AHEAD_S, MIN_AHEAD_S, QUIET_S, MAX_AHEAD, SWITCH_INTERVAL_S = 2e-4, 0.5, 5e-3, 1e-3, 20_000, 1e-4


class _ReadAhead:
    """The messages of one pass, read ahead of their put time: ``(offset_s, topic, data)`` with
    ``offset_s = (log_time - log_time_0) / rate`` in ``buf``; ``fill(now_s, next_put_s)`` reads
    while it can without making the next put late (module constants)."""

    def __init__(self, messages, rate: float) -> None:
        self._it, self._rate = iter(messages), rate
        self.buf: deque[tuple[float, str, bytes]] = deque()
        self._first_ns: int | None = None
        self.done, self.longest_read_s = False, 0.0

    def _read_one(self) -> None:
        t = time.perf_counter()
        raw = next(self._it, None)
        self.longest_read_s = max(self.longest_read_s, time.perf_counter() - t)
        if raw is None:
            self.done = True
            return
        if self._first_ns is None:
            self._first_ns = raw.log_time_ns
        self.buf.append(((raw.log_time_ns - self._first_ns) * 1e-9 / self._rate, raw.topic, raw.data))

    def fill(self, elapsed_s: float, slack_until_s: float | None) -> None:
        """Read until ``AHEAD_S`` past ``elapsed_s`` (the pass's clock) is buffered; with
        ``slack_until_s`` (perf_counter time of the next put) stop while the next read could
        overrun it, unless less than ``MIN_AHEAD_S`` is buffered or only the next message is
        (the pass would end with it)."""
        buf, clock = self.buf, time.perf_counter
        while not self.done and len(buf) < MAX_AHEAD and (not buf or buf[-1][0] < elapsed_s + AHEAD_S):
            if (slack_until_s is not None and len(buf) > 1 and buf[-1][0] >= elapsed_s + MIN_AHEAD_S
                    and slack_until_s - clock() < max(5e-4, 1.5 * self.longest_read_s)):
                return
            self._read_one()

    def fill_before(self, t0_s: float, due_s: float, quiet_until_s: float) -> None:
        """Read ahead before the put due at ``due_s`` (perf_counter; the pass began at ``t0_s``):
        not before ``quiet_until_s`` (sleeping until then when the put comes later), and before
        it only what keeps ``MIN_AHEAD_S`` (or one message past the next) buffered."""
        clock = time.perf_counter
        if clock() < quiet_until_s < due_s - SPIN_S:
            time.sleep(max(0.0, quiet_until_s - clock()))
        now = clock()
        self.fill(now - t0_s, due_s if now >= quiet_until_s else now)


def _real_time(priority: int):
    """Run the calling thread under ``SCHED_FIFO`` ``priority`` (> 0) and the process's threads
    that are not Python's (Zenoh's: they send what the player puts, and a put waits for a lock
    they hold) at ``priority - 1``; other Python threads (an in-process recorder's writer) keep
    theirs. Returns the function that gives every changed thread its policy back (a warning on
    stderr, and nothing changed, when refused)."""
    me, saved = threading.get_native_id(), []
    python_threads = {t.native_id for t in threading.enumerate()}
    native = [t for t in map(int, os.listdir("/proc/self/task")) if t not in python_threads]
    try:
        for tid, prio in [(me, priority), *((t, max(1, priority - 1)) for t in native)]:
            try:
                saved.append((tid, os.sched_getscheduler(tid), os.sched_getparam(tid)))
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
            except ProcessLookupError:  # the thread ended meanwhile
                continue
    except OSError as exc:
        print(f"warning: cannot run the player under SCHED_FIFO {priority}: {exc}", file=sys.stderr)
    return lambda: _restore(saved)


def _restore(saved) -> None:
    for tid, policy, param in reversed(saved):
        try:
            os.sched_setscheduler(tid, policy, param)
        except OSError:
            continue


def play(path: str | Path, bus, *, rate: float = 1.0, loop: bool = False, topics: Sequence[str] | None = None,
         stop=None, lossless: bool = True, fifo_priority: int = 0) -> int:
    """Publish ``path`` on ``bus`` (module docstring); returns the messages put. ``stop()``
    true ends it (checked before each put). ``fifo_priority`` > 0: the calling thread plays
    under ``SCHED_FIFO`` at that priority, Zenoh's threads one below (``_real_time``: other
    processes then cannot delay a put nor its sending)."""
    if not rate > 0:
        raise RecordingError(f"--rate must be > 0, got {rate}")
    if not (isinstance(fifo_priority, int) and 0 <= fifo_priority <= 99):
        raise RecordingError(f"--fifo-priority must be an integer 0-99, got {fifo_priority!r}")
    publishers: dict[str, object] = {}
    sent, clock, switch_s = 0, time.perf_counter, sys.getswitchinterval()
    with Recording(path) as rec:
        unknown = [t for t in topics or () if t not in rec.channels]
        if unknown:
            raise RecordingError(f"{rec.path}: topics not recorded: {', '.join(unknown)}; recorded: "
                                 f"{', '.join(rec.channels)}")
        for topic in topics or rec.channels:  # declared before the clock starts: none is declared mid-schedule
            publishers[topic] = bus.publisher(topic, lossless=lossless)
        puts = {k: p.put for k, p in publishers.items()}
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        restore = _real_time(fifo_priority) if fifo_priority else (lambda: None)
        try:
            while True:
                ahead = _ReadAhead(rec.raw_messages(list(topics) if topics else None), rate)
                ahead.fill(0.0, None)  # the first AHEAD_S read before the clock starts
                buf, t0, sent_before, last_put = ahead.buf, clock(), sent, -QUIET_S
                while buf:
                    offset_s, topic, data = buf[0]
                    due = t0 + offset_s
                    if not ahead.done:
                        ahead.fill_before(t0, due, last_put + QUIET_S)
                    while (remaining := due - clock()) > 0:  # sleep, then spin the last SPIN_S
                        if remaining > SPIN_S:
                            time.sleep(remaining - SPIN_S)
                    if stop is not None and stop():
                        return sent
                    buf.popleft()
                    puts[topic](data)
                    last_put = clock()
                    sent += 1
                if not loop or sent == sent_before:  # an empty selection does not spin forever
                    return sent
        finally:
            restore()
            sys.setswitchinterval(switch_s)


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
    p.add_argument("--fifo-priority", type=int, default=0, metavar="N",
                   help="play under the real-time SCHED_FIFO policy at priority N (1-99; needs the right to: "
                        "root or CAP_SYS_NICE): other processes then cannot delay a put (default 0: normal)")
    add_bus_arguments(p)
    p.set_defaults(func=handler(_play_cli))


def _play_cli(args: argparse.Namespace) -> int:
    with ZenohBus(bus_config_from_args(args)) as bus:
        time.sleep(1.0)  # let subscribers find the new session before the first message
        try:
            sent = play(args.file, bus, rate=args.rate, loop=args.loop, topics=args.topics, lossless=not args.topic_qos,
                        fifo_priority=args.fifo_priority)
        except KeyboardInterrupt:
            return 130
    print(f"played {sent} messages of {args.file}")
    return 0
