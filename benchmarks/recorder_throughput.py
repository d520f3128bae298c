"""Recorder throughput: how fast bus messages become MCAP, and whether real-time Zenoh
traffic at (multiples of) the session rates is recorded without drops.

Usage: ``.venv/bin/python benchmarks/recorder_throughput.py [--seconds S] [--cpu-only]``

1. Burst (LocalBus): the session mix of topics, published back to back; reports the
   callback rate (what the bus side sustains) and the end-to-end rate until every message
   is in the file, per compression and with/without payload validation.
2. Real time (two ZenohBus sessions on loopback, one process): the session traffic at 1x,
   4x and 8x its rates (1x = 1,710 messages/s); reports received/published and drops.
3. The same with the recorder in its own process (``exograsp record``), as deployed.
4. CPU per message (``--cpu-only`` runs only this): ``exograsp record`` in its own process fed
   the mix of a 1 kHz session (``SESSION_1KHZ_MIX``: the two command topics at 1 kHz, the
   other topics at their rates, 3,910 messages/s) from this process; the recorder's
   utime + stime (``/proc/<pid>/stat``, per thread from ``/proc/<pid>/task``) over the
   traffic, as a share of one core and as CPU µs per message (idle share measured first).
5. ``--session``: only the recorder's CPU in a 20 s ``exograsp session --sim --rate-hz 1000``.
6. ``--writer``: only the writer's CPU per message, messages already queued (one thread).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hardware.clock import SimClock, WallClock
from recordings.mcap_writer import RECORDER_STATS_METADATA
from recordings.reader import Recording
from recordings.recorder import Recorder, RecorderConfig
from recordings.traffic import SessionTraffic, run_traffic
from teleop.bus import BusConfig, LocalBus, ZenohBus, topics

#: Topic -> rate [Hz] of a ``--rate-hz 1000`` session: the commands at the loop rate.
SESSION_1KHZ_MIX = {k: (1000.0 if k in (topics.HAND_COMMANDS, topics.EXO_MOTOR_COMMANDS) else s.rate_hz)
                    for k, s in topics.TOPICS.items() if s.rate_hz > 0}


class _Capture:
    """A bus stand-in that only records what SessionTraffic would publish."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []

    def publisher(self, key):
        items = self.items

        class _P:
            def put(self, payload):
                items.append((key, payload))

        return _P()


def burst(tmp: Path, seconds: float, cases=None) -> dict:
    """Prints and returns {(compression, validate): (callback msg/s, end-to-end msg/s)} and the traffic's msg/s."""
    cap = _Capture()
    run_traffic(SessionTraffic(cap, SimClock()), seconds)
    items = cap.items
    mbytes = sum(len(p) for _, p in items) / 1e6
    print(f"burst: {len(items)} messages ({mbytes:.1f} MB) = {seconds:.0f} s of session traffic")
    print(f"  {'compression':<12}{'validate':<10}{'callback msg/s':>16}{'end-to-end msg/s':>18}{'MB/s':>8}"
          f"{'ratio':>7}{'dropped':>9}")
    out = {"traffic_msg_s": len(items) / seconds}
    for compression, validate in cases or [(c, v) for c in ("zstd", "lz4", "none") for v in (True, False)]:
        if True:
            path = tmp / f"burst_{compression}_{validate}.mcap"
            clock = SimClock()
            with LocalBus() as bus:
                rec = Recorder(bus, path, {}, clock, config=RecorderConfig(compression=compression, validate=validate))
                pubs = {k: bus.publisher(k) for k in {k for k, _ in items}}
                t0 = time.perf_counter()
                for key, payload in items:
                    pubs[key].put(payload)
                t_cb = time.perf_counter() - t0
                stats = rec.close()
                t_all = time.perf_counter() - t0
            dropped = sum(c.dropped for c in stats.values())
            print(f"  {compression:<12}{str(validate):<10}{len(items) / t_cb:16.0f}{len(items) / t_all:18.0f}"
                  f"{mbytes / t_all:8.1f}{mbytes * 1e6 / path.stat().st_size:7.1f}{dropped:9d}")
            out[(compression, validate)] = (len(items) / t_cb, len(items) / t_all)
    return out


def bench(quick: bool):
    """Rows for ``exograsp bench``: the recorder's end-to-end rate against the session's traffic rate."""
    from exograsp.bench import Row

    with tempfile.TemporaryDirectory() as tmp:
        r = burst(Path(tmp), 1.0 if quick else 10.0, cases=[("zstd", True)])
    return [Row("recorder end-to-end rate (burst, zstd, validated)", r[("zstd", True)][1], "msg/s",
                "session traffic rate", r["traffic_msg_s"]),
            Row("recorder callback rate (burst)", r[("zstd", True)][0], "msg/s", "session traffic rate",
                r["traffic_msg_s"])]


def realtime(tmp: Path, seconds: float) -> None:
    print(f"real time over Zenoh (loopback, one process), {seconds:.0f} s per rate:")
    print(f"  {'rate':<6}{'published':>10}{'received':>10}{'written':>9}{'dropped':>9}{'msg/s':>8}")
    for factor in (1, 4, 8):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        with ZenohBus(BusConfig(listen=(endpoint,))) as rbus, ZenohBus(BusConfig(connect=(endpoint,))) as pbus:
            rec = Recorder(rbus, tmp / f"rt_{factor}.mcap", {}, WallClock())
            traffic = SessionTraffic(pbus, WallClock(), rate_scale=factor)  # declares the publishers
            time.sleep(1.0)  # let Zenoh propagate the declarations before counting
            sent = run_traffic(traffic, seconds)
            time.sleep(0.5)
            stats = rec.close()
        received = sum(c.received for c in stats.values())
        written = sum(c.written for c in stats.values())
        dropped = sum(c.dropped for c in stats.values())
        print(f"  {factor}x{'':<4}{sent:10d}{received:10d}{written:9d}{dropped:9d}{sent / seconds:8.0f}")
        short = {k: n - stats[k].received for k, n in traffic.published.items() if k in stats and n > stats[k].received}
        if short:
            print(f"      not received (lost by the transport, before the recorder): {short}")


def realtime_process(tmp: Path, seconds: float) -> None:
    """The deployment shape: ``exograsp record`` in its own process, traffic from this one."""
    print(f"real time over Zenoh, recorder in its own process ('exograsp record'), {seconds:.0f} s per rate:")
    print(f"  {'rate':<6}{'published':>10}{'in file':>10}{'lost':>7}{'msg/s':>8}")
    exe = Path(sys.executable).parent / "exograsp"
    for factor in (1, 4, 8):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        proc = subprocess.Popen([str(exe), "record", "--out", str(tmp), "--listen", endpoint,
                                 "--session-id", f"proc_{factor}"], stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()
        with ZenohBus(BusConfig(connect=(endpoint,))) as pbus:
            traffic = SessionTraffic(pbus, WallClock(), rate_scale=factor)  # declares the publishers
            time.sleep(1.0)  # let Zenoh propagate the declarations before counting
            sent = run_traffic(traffic, seconds)
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
        with Recording(tmp / f"proc_{factor}.mcap") as rec:
            counts = rec.message_counts
        in_file = sum(counts.values())
        print(f"  {factor}x{'':<4}{sent:10d}{in_file:10d}{sent - in_file:7d}{sent / seconds:8.0f}")
        short = {k: n - counts.get(k, 0) for k, n in traffic.published.items() if n > counts.get(k, 0)}
        if short:
            print(f"      missing per topic: {short}")


def _cpu_s(pid: int) -> tuple[float, dict[str, float]]:
    """utime + stime of process ``pid`` [s], and per thread name (summed over same names)."""
    tick = os.sysconf("SC_CLK_TCK")

    def read(path: str) -> tuple[str, float]:
        text = Path(path).read_text()
        rest = text[text.rindex(")") + 2:].split()
        return text[text.index("(") + 1:text.rindex(")")], (int(rest[11]) + int(rest[12])) / tick

    threads: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name, cpu = read(str(task / "stat"))
        except OSError:  # a thread that just ended
            continue
        threads[name] = threads.get(name, 0.0) + cpu
    return read(f"/proc/{pid}/stat")[1], threads


def cpu_per_message(tmp: Path, seconds: float, compression: str = "zstd") -> dict:
    """Recorder process CPU over ``seconds`` of the 1 kHz session mix: share of a core, µs/message."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    exe = Path(sys.executable).parent / "exograsp"
    proc = subprocess.Popen([str(exe), "record", "--out", str(tmp), "--listen", endpoint, "--session-id", "cpu",
                             "--compression", compression], stdout=subprocess.PIPE, text=True)
    proc.stdout.readline()
    cap = _Capture()
    gen = SessionTraffic(cap, SimClock())
    for _ in range(200):  # 1 s of each topic's messages
        gen.step()
    cache = {k: [p for key, p in cap.items if key == k] for k in SESSION_1KHZ_MIX}
    every = {k: max(1, round(1000.0 / hz)) for k, hz in SESSION_1KHZ_MIX.items()}
    clock = WallClock()
    with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
        pubs = {k: bus.publisher(k) for k in SESSION_1KHZ_MIX}
        time.sleep(1.0)  # links up
        idle0, t_idle = _cpu_s(proc.pid)[0], time.monotonic()
        time.sleep(2.0)
        idle_share = (_cpu_s(proc.pid)[0] - idle0) / (time.monotonic() - t_idle)
        cpu0, threads0 = _cpu_s(proc.pid)
        t0, sent = clock.now_s(), 0
        for i in range(int(seconds * 1000)):
            for k, pub in pubs.items():
                if i % every[k] == 0:
                    pub.put(cache[k][(i // every[k]) % len(cache[k])])
                    sent += 1
            clock.sleep_until_s(t0 + (i + 1) * 1e-3)
        elapsed = clock.now_s() - t0
        cpu1, threads1 = _cpu_s(proc.pid)
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=60)
    with Recording(tmp / "cpu.mcap") as rec:
        in_file = sum(rec.message_counts.values())
        books = rec.metadata_values(RECORDER_STATS_METADATA)
    dropped = sum(c["dropped"] for k, c in books.items() if isinstance(c, dict))
    share = (cpu1 - cpu0) / elapsed
    out = {"compression": compression, "msg_s": sent / elapsed, "sent": sent, "in_file": in_file,
           "core_share": share, "idle_core_share": idle_share, "cpu_us_per_msg": (cpu1 - cpu0) / sent * 1e6,
           "threads": {k: (v - threads0.get(k, 0.0)) / elapsed for k, v in threads1.items()},
           "load_1min": os.getloadavg()[0]}
    print(f"recorder process CPU, {seconds:.0f} s of the 1 kHz session mix ({out['msg_s']:.0f} msg/s, {compression}, "
          f"load {out['load_1min']:.1f}): {100 * share:.1f} % of a core (idle {100 * idle_share:.1f} %), "
          f"{out['cpu_us_per_msg']:.1f} µs/message; {sent - in_file} of {sent} not in the file ({dropped} dropped "
          "by the recorder, the rest lost on the bus)")
    print("  threads: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in sorted(out["threads"].items(),
                                                                         key=lambda kv: -kv[1]) if v > 0.001))
    return out


def writer_cpu(tmp: Path, seconds: float = 10.0) -> dict:
    """The writer's own CPU per message (``time.thread_time``, this thread): ``seconds`` of the
    session mix already queued, written by ``Recorder._drain`` per compression and validation."""
    cap = _Capture()
    run_traffic(SessionTraffic(cap, SimClock()), seconds)

    class _NoBus:
        def subscribe(self, key_expr, callback):
            return type("S", (), {"close": lambda self: None})()

    out = {}
    for compression in ("zstd", "lz4", "none"):
        for validate in (True, False):
            path = tmp / f"w_{compression}_{validate}.mcap"
            rec = Recorder(_NoBus(), path, {}, SimClock(), config=RecorderConfig(compression=compression,
                                                                                validate=validate))
            rec._stop.set()  # its thread ends; this one writes
            rec._thread.join()
            rec._queue.extend((k, p, i * 1000) for i, (k, p) in enumerate(cap.items))
            t0 = time.thread_time()
            while rec._drain(1024):
                pass
            rec._writer.flush()
            out[(compression, validate)] = (time.thread_time() - t0) / len(cap.items) * 1e6
            rec.close()
            print(f"  writer, {compression:<5} validate={validate!s:<5}: {out[(compression, validate)]:5.1f} µs/message, "
                  f"{path.stat().st_size / 1e6:.2f} MB")
    return out


def session_cpu(out: Path, seconds: float = 20.0) -> dict:
    """``exograsp session --sim --rate-hz 1000``: its recorder's CPU (``/proc``, sampled every 0.5 s)
    over the steady part, from 3 s after its first message to 1 s before its last."""
    exe = Path(sys.executable).parent / "exograsp"
    proc = subprocess.Popen([str(exe), "session", "--sim", "--rate-hz", "1000", "--duration", str(seconds), "--json",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    pid = None
    while pid is None and proc.poll() is None:
        for d in Path("/proc").iterdir():
            try:
                argv = (d / "cmdline").read_bytes().split(b"\0") if d.name.isdigit() else []
            except OSError:
                continue
            if b"record" in argv and str(out).encode() in argv:
                pid = int(d.name)
        time.sleep(0.05)
    samples = []  # (time [s], process CPU [s])
    while proc.poll() is None:
        try:
            samples.append((time.monotonic(), _cpu_s(pid)[0]))
        except OSError:  # it has ended
            break
        time.sleep(0.5)
    report = json.loads(proc.communicate()[0].strip().splitlines()[0])
    with Recording(report["recording"] if "recording" in report else next(out.glob("*.mcap"))) as rec:
        log_s = np.sort([m.log_time_ns for m in rec.raw_messages(list(rec.channels))]) * 1e-9
    window = [(t, c) for t, c in samples if log_s[0] + 3.0 <= t <= log_s[-1] - 1.0]
    (ta, ca), (tb, cb) = window[0], window[-1]
    n = int(np.sum((log_s >= ta) & (log_s <= tb)))
    res = {"core_share": (cb - ca) / (tb - ta), "msg_s": n / (tb - ta), "cpu_us_per_msg": (cb - ca) / n * 1e6,
           "overruns": {k: report[k]["overruns"] for k in ("hand_rate", "exo_rate") if k in report},
           "load_1min": os.getloadavg()[0]}
    print(f"session recorder ({tb - ta:.1f} s steady, {res['msg_s']:.0f} msg/s, load {res['load_1min']:.1f}): "
          f"{100 * res['core_share']:.1f} % of a core, {res['cpu_us_per_msg']:.1f} µs/message; "
          f"overruns {res['overruns']}")
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="traffic duration per run (default 5)")
    parser.add_argument("--cpu-only", action="store_true", help="only the recorder process's CPU per message")
    parser.add_argument("--compression", default="zstd", help="for the CPU run (zstd, lz4, none)")
    parser.add_argument("--session", action="store_true",
                        help="only the recorder's CPU in a 20 s 'exograsp session --sim --rate-hz 1000'")
    parser.add_argument("--writer", action="store_true", help="only the writer's CPU per message (queued messages)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.writer:
            writer_cpu(Path(tmp))
            return
        if args.session:
            session_cpu(Path(tmp) / "session")
            return
        cpu_per_message(Path(tmp), max(args.seconds, 10.0), args.compression)
        if args.cpu_only:
            return
        burst(Path(tmp), 2 * args.seconds)
        realtime(Path(tmp), args.seconds)
        realtime_process(Path(tmp), args.seconds)


if __name__ == "__main__":
    main()
