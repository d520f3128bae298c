"""Relative timing of ``recordings play``: each message's arrival offset against its recorded one.

Usage: ``PYTHONPATH=$PWD .venv/bin/python benchmarks/play_timing.py [--seconds 5] [--runs 1]
[--cases local,record,subscriber]``

A lockstep recording of the session traffic (``recordings.traffic``, ``--seconds`` long) is
played at rate 1 into a receiver; message ``i`` of topic ``k`` in the file is matched with
the ``i``-th arrival on ``k`` (lossless publishers keep each topic's order; topics of other
priorities may overtake each other). The error of message ``m`` is
``e_m = (a_m - a_0) - (l_m - l_0)``: arrival ``a`` and recorded log time ``l``, both from
the file's first message. Cases:

- ``local``: player and ``recordings.Recorder`` in one process on a ``LocalBus`` (the
  recorder stamps inside the player's put; what ``tests/test_play.py`` does);
- ``record``: ``play()`` in a child process on a ``ZenohBus``, ``exograsp record`` in another,
  over loopback TCP: the errors are the recorded ``log_time``\\ s;
- ``subscriber``: the same player into a bare Zenoh subscriber process that only stamps
  ``time.perf_counter_ns()`` per sample (no writer thread): the player and the transport alone.

For the child-process cases the player also saves the time of each put, so its own schedule
error (put time against due time, ``p_m - p_0 - (l_m - l_0)``) is given beside the arrival's,
and their difference, the transit (``(a_m - p_m) - (a_0 - p_0)``: the time from put to arrival,
against the first message's).
Printed per case: p50/p99/max of ``|e|`` [ms] and the share over 1 ms, with the load average;
``--fifo 0,50`` runs every case with the player under the normal scheduler and under ``SCHED_FIFO`` 50
(``recordings play --fifo-priority``), alternating. The receiving process runs at
``--receiver-nice`` (-10, as ``exograsp session`` runs its recorder: ``process.recorder_nice``),
with ``--receiver-fifo N`` under ``chrt -f N``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from hardware.clock import SimClock
from recordings.reader import Recording
from recordings.recorder import Recorder
from recordings.traffic import SessionTraffic, run_traffic
from teleop.bus import LocalBus, topics

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
META = {"exograsp.session": {"id": "bench"}}

PLAYER = """
import sys, time, numpy as np
from recordings.play import play
from teleop.bus import BusConfig, ZenohBus
class Timed:  # the bus, with the time of every put
    def __init__(self, bus): self.bus, self.t = bus, []
    def publisher(self, key, **kw):
        pub, t, clock = self.bus.publisher(key, **kw), self.t, time.perf_counter_ns
        class P:
            def put(self, data): pub.put(data); t.append(clock())
        return P()
with ZenohBus(BusConfig(connect=(sys.argv[2],))) as bus:
    time.sleep(1.0)
    timed = Timed(bus)
    play(sys.argv[1], timed, **({"fifo_priority": int(sys.argv[4])} if int(sys.argv[4]) else {}))
    time.sleep(0.5)
np.save(sys.argv[3], np.array(timed.t, dtype=np.int64))
"""

SUBSCRIBER = """
import signal, sys, time, numpy as np
from teleop.bus import BusConfig, ZenohBus
got, clock = [], time.perf_counter_ns
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})  # before Zenoh's threads: sigwait takes it
with ZenohBus(BusConfig(listen=(sys.argv[1],))) as bus:
    bus.subscribe("exograsp/**", lambda k, p: got.append((k, clock())))
    print("listening", flush=True)
    signal.sigwait({signal.SIGINT})
keys = sorted({k for k, _ in got})
np.savez(sys.argv[2], keys=np.array(keys), key=np.array([keys.index(k) for k, _ in got]),
         t=np.array([t for _, t in got], dtype=np.int64))
"""


def generate(path: Path, seconds: float) -> None:
    """``seconds`` of lockstep session traffic recorded to ``path`` (1,710 messages/s)."""
    clock = SimClock()
    with LocalBus() as bus:
        recorder = Recorder(bus, path, META, clock)
        run_traffic(SessionTraffic(bus, clock), seconds)
        recorder.close()


def source(path: Path) -> tuple[list[str], np.ndarray]:
    """Topics and log times [ns] of the file's messages, in file order."""
    with Recording(path) as rec:
        msgs = [(m.topic, m.log_time_ns) for m in rec.raw_messages()]
    return [k for k, _ in msgs], np.array([t for _, t in msgs], dtype=np.int64)


def errors_ms(topics: list[str], log_ns: np.ndarray, arrivals: dict[str, list[int]]) -> np.ndarray:
    """``e_m`` [ms] (module docstring): the i-th arrival on a topic is its i-th message."""
    seen: dict[str, int] = defaultdict(int)
    arr = np.empty(len(topics), dtype=np.int64)
    for m, k in enumerate(topics):
        i = seen[k]
        seen[k] += 1
        got = arrivals.get(k, [])
        if i >= len(got):
            raise SystemExit(f"{k}: {len(got)} arrived of {topics.count(k)} (lost: not a timing figure)")
        arr[m] = got[i]
    return ((arr - arr[0]) - (log_ns - log_ns[0])) * 1e-6


def by_topic(keys, times) -> dict[str, list[int]]:
    out: dict[str, list[int]] = defaultdict(list)
    for k, t in zip(keys, times):
        out[str(k)].append(int(t))
    return out


def run_local(path: Path, out: Path, fifo: int = 0) -> dict[str, np.ndarray]:
    from recordings.play import play

    dst = out / "local.mcap"
    with LocalBus() as bus:
        recorder = Recorder(bus, dst, META)
        play(path, bus, **({"fifo_priority": fifo} if fifo else {}))
        recorder.close()
    topics, log_ns = source(path)
    got_topics, got_ns = source(dst)
    dst.unlink()
    return {"arrival": errors_ms(topics, log_ns, by_topic(got_topics, got_ns))}


def _free_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def run_remote(path: Path, out: Path, receiver: str, fifo: int = 0, receiver_nice: int = 0,
               receiver_fifo: int = 0) -> dict[str, np.ndarray]:
    endpoint = _free_endpoint()
    if receiver == "record":
        cmd = [sys.executable, "-m", "exograsp", "record", "--out", str(out), "--listen", endpoint,
               "--session-id", "played"]
        ready = "recording to"
    else:
        cmd = [sys.executable, "-c", SUBSCRIBER, endpoint, str(out / "sub.npz")]
        ready = "listening"
    if receiver_fifo:
        cmd = ["chrt", "-f", str(receiver_fifo), *cmd]
    rec = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=ENV,
                           preexec_fn=(lambda: os.nice(receiver_nice)) if receiver_nice else None)
    if ready not in rec.stdout.readline():
        rec.kill()
        raise SystemExit(f"{receiver} did not start")
    puts = out / "puts.npy"
    player = subprocess.run([sys.executable, "-c", PLAYER, str(path), endpoint, str(puts), str(fifo)],
                            capture_output=True, text=True, env=ENV)
    time.sleep(1.0)
    rec.send_signal(signal.SIGINT)
    rec.wait(120)
    if player.returncode:
        raise SystemExit(player.stderr[-2000:])
    keys, log_ns = source(path)
    if receiver == "record":
        got_topics, got_ns = source(out / "played.mcap")
        (out / "played.mcap").unlink()
        arrivals = by_topic(got_topics, got_ns)
    else:
        z = np.load(out / "sub.npz")
        arrivals = by_topic(z["keys"][z["key"]], z["t"])
    put_ns = np.load(puts)
    # a fresh `exograsp record` announces itself on READY, which a played session file holds too
    kept = np.array([k != topics.READY or receiver != "record" for k in keys])
    keys, log_ns, put_ns = [k for k, keep in zip(keys, kept) if keep], log_ns[kept], put_ns[kept]
    put_err, arrival_err = ((put_ns - put_ns[0]) - (log_ns - log_ns[0])) * 1e-6, errors_ms(keys, log_ns, arrivals)
    return {"put": put_err, "arrival": arrival_err, "transit": arrival_err - put_err}


def summary(err_ms: np.ndarray) -> str:
    """``|e|`` p50/p99/max and share > 1 ms; the median of ``e`` (an offset of every message
    but the first: the first one's own delay) and the p99 of ``|e - median(e)|`` (the spread
    without that offset)."""
    a, mid = np.abs(err_ms), float(np.median(err_ms))
    return (f"p50 {np.percentile(a, 50):.3f} ms, p99 {np.percentile(a, 99):.3f} ms, max {a.max():.2f} ms, "
            f"{100 * np.mean(a > 1.0):.1f} % > 1 ms (n {a.size}); median e {mid:+.3f} ms, "
            f"p99 |e - median| {np.percentile(np.abs(err_ms - mid), 99):.3f} ms")


def measure(path: Path, case: str, out: Path, fifo: int = 0, receiver_nice: int = 0,
            receiver_fifo: int = 0) -> dict[str, np.ndarray]:
    if case == "local":
        return run_local(path, out, fifo)
    return run_remote(path, out, case, fifo, receiver_nice, receiver_fifo)


def bench(quick: bool):
    """Rows for ``exograsp bench``: the arrival p99 of each case against the issue's 1 ms."""
    from exograsp.bench import Row

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "src.mcap"
        generate(path, 0.5 if quick else 5.0)
        for case in ("local",) if quick else ("local", "record", "subscriber"):
            err = measure(path, case, Path(tmp))["arrival"]
            rows.append(Row(f"play relative timing error p99 ({case})", float(np.percentile(np.abs(err), 99)), "ms",
                            "target", 1.0))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--cases", default="local,record,subscriber")
    p.add_argument("--fifo", default="0", help="player SCHED_FIFO priorities to compare, e.g. 0,50 (0: normal)")
    p.add_argument("--receiver-nice", type=int, default=-10,
                   help="niceness of the receiving process (default -10: exograsp session's recorder_nice)")
    p.add_argument("--receiver-fifo", type=int, default=0,
                   help="run the receiving process under SCHED_FIFO at this priority (chrt -f; default 0: no)")
    p.add_argument("--file", type=Path, default=None, help="play this recording instead of a generated one")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.file or Path(tmp) / "src.mcap"
        if args.file is None:
            generate(path, args.seconds)
        for i in range(args.runs):
            for fifo in map(int, args.fifo.split(",")):
                for case in args.cases.split(","):
                    load = os.getloadavg()[0]
                    res = measure(path, case, Path(tmp), fifo, args.receiver_nice, args.receiver_fifo)
                    for what, err in res.items():
                        print(f"run {i} fifo {fifo:2d} {case:10s} {what:7s}: {summary(err)}; load {load:.2f}", flush=True)


if __name__ == "__main__":
    main()
