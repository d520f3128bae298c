"""Replay peak memory and time for long lockstep recordings (bounded-memory replay).

Usage: ``PYTHONPATH=$PWD .venv/bin/python benchmarks/replay_memory.py [--minutes 10 60] [--rate-hz HZ]
[--check-first-s 60] [--dir /tmp/exograsp_bench]``

For each length, a lockstep recording of the session traffic (``recordings.traffic``, 1,710
messages/s, an episode every 20 s) is generated once (kept in ``--dir``), then replayed to an
.rrd in a fresh process (``exograsp replay --save``, ``--rate-hz`` passed on); the child's
peak RSS (``ru_maxrss``; and its RSS sampled every 2 s from ``/proc``: the median of the
second half shows whether it still grows) and wall time are reported, with the machine load
(``os.getloadavg``). ``--check-first-s T``: the recording is also replayed with ``--end T``,
and the rows per entity (static and on ``session_time`` before T) of both .rrd files are
compared (read chunk by chunk with ``rerun.chunk.RrdReader``): streaming must not lose,
merge or add a row.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pyarrow.compute as pc
from rerun.chunk import RrdReader

from math import ceil as math_ceil

from hardware.clock import SimClock
from recordings.keys import KeyEvents
from recordings.recorder import Recorder
from recordings.traffic import SessionTraffic, run_traffic
from sim_backend.svh_model import urdf_path
from teleop.bus import LocalBus

ROOT = Path(__file__).resolve().parent.parent
META = {"exograsp.session": {"id": "bench"}, "object": {"name": "sphere", "radius_m": "0.04"}}


def generate(path: Path, minutes: float, start_s: float = 0.0) -> None:
    """``minutes`` of lockstep session traffic recorded to ``path``, sim time from ``start_s``."""
    clock = SimClock(start_s)
    with LocalBus() as bus:
        recorder = Recorder(bus, path, META, clock, urdf=urdf_path())
        traffic = SessionTraffic(bus, clock)
        keys = KeyEvents(bus, clock, label="large_diameter")
        ticks = int(round(minutes * 60 / traffic.period_s))
        per_20s = int(round(20 / traffic.period_s))
        script = {}
        for i in range(0, ticks, per_20s):
            script.update({i + 10: "s", i + per_20s // 2: "m", i + per_20s - 10: "e"})
        run_traffic(traffic, minutes * 60, keys, script)
        recorder.close()


def generate_segmented(path: Path, minutes: float, segment_min: float) -> None:
    """The same traffic as ``generate``, as consecutive ``segment_min`` pieces generated in
    parallel child processes (sim time of piece k from k * segment_min), then joined with
    ``exograsp recordings merge`` (their times do not overlap: the merge is a concatenation)."""
    n = int(math_ceil(minutes / segment_min))
    parts = [path.with_name(f"{path.stem}.seg{k}.mcap") for k in range(n)]
    procs = []
    for k, part in enumerate(parts):
        if part.exists():
            continue
        code = (f"from pathlib import Path; from benchmarks.replay_memory import generate; "
                f"generate(Path({str(part) + '.part'!r}), {min(segment_min, minutes - k * segment_min)!r}, "
                f"{k * segment_min * 60.0!r}); Path({str(part) + '.part'!r}).rename({str(part)!r})")
        procs.append(subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": str(ROOT)}))
    if any(p.wait() for p in procs):
        raise SystemExit("a segment generator failed")
    subprocess.run([sys.executable, "-m", "exograsp", "recordings", "merge", *map(str, parts), "--out", str(path)],
                   check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def run_replay(rec: Path, out: Path, extra: list[str]) -> dict:
    """``exograsp replay rec --save out extra...`` in a child: wall time, peak and sampled RSS."""
    out.unlink(missing_ok=True)
    t0 = time.perf_counter()
    err = out.with_suffix(".stderr.txt").open("w+")  # a file, not a pipe: a full pipe would stall the child
    proc = subprocess.Popen([sys.executable, "-m", "exograsp", "replay", str(rec), "--save", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=err, text=True)
    samples = []
    while proc.poll() is None:
        try:
            with open(f"/proc/{proc.pid}/status") as f:
                samples.append(next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024)
        except (OSError, StopIteration):
            pass
        time.sleep(2.0)
    stdout, _ = proc.communicate()
    err.seek(0)
    stderr = err.read()
    err.close()
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # max over the children so far
    if proc.returncode:
        print(stderr[-2000:])
        raise SystemExit(proc.returncode)
    half = samples[len(samples) // 2:] or [0.0]
    return {"wall_s": time.perf_counter() - t0, "peak_mb": usage.ru_maxrss / 1024,
            "sampled_peak_mb": max(samples or [0.0]), "late_median_mb": statistics.median(half),
            "summary": stdout.strip().splitlines()[-1]}


def rows_before(rrd: Path, t_s: float) -> Counter:
    """(entity, "static" | "temporal") → rows, temporal ones with ``session_time < t_s``."""
    rows: Counter = Counter()
    limit = int(round(t_s * 1e9))
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static:
            rows[(chunk.entity_path, "static")] += chunk.num_rows
        elif "session_time" in chunk.timeline_names:
            t = chunk.to_record_batch().column("session_time").cast("int64")
            rows[(chunk.entity_path, "temporal")] += int(pc.sum(pc.less(t, limit)).as_py() or 0)
    return +rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0])
    p.add_argument("--dir", type=Path, default=Path("/tmp/exograsp_bench"))
    p.add_argument("--segment-min", type=float, default=None, metavar="M",
                   help="generate recordings longer than M minutes as M-minute pieces in parallel, then merge them")
    p.add_argument("--rate-hz", type=float, default=None, help="passed to exograsp replay (default: every message)")
    p.add_argument("--check-first-s", type=float, default=None, metavar="T",
                   help="also replay --end T and compare the rows of the first T seconds")
    args = p.parse_args()
    extra = ["--rate-hz", str(args.rate_hz)] if args.rate_hz else []
    args.dir.mkdir(parents=True, exist_ok=True)
    print(f"load average at start: {os.getloadavg()}")
    for minutes in args.minutes:
        rec = args.dir / f"lockstep_{minutes:g}min.mcap"
        if not rec.exists():
            t0 = time.perf_counter()
            if args.segment_min and minutes > args.segment_min:
                generate_segmented(rec, minutes, args.segment_min)
            else:
                generate(rec, minutes)
            print(f"generated {rec} ({rec.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t0:.0f} s")
        tag = f"{minutes:g}min" + (f"_{args.rate_hz:g}hz" if args.rate_hz else "")
        out = args.dir / f"replay_{tag}.rrd"
        r = run_replay(rec, out, extra)
        print(f"{minutes:g} min{' at ' + str(args.rate_hz) + ' Hz' if args.rate_hz else ''}: replay {r['wall_s']:.0f} s, "
              f"peak RSS {r['peak_mb']:.0f} MB (sampled {r['sampled_peak_mb']:.0f} MB, median of the second half "
              f"{r['late_median_mb']:.0f} MB), rrd {out.stat().st_size / 1e6:.0f} MB; load {os.getloadavg()}", flush=True)
        print("  " + r["summary"], flush=True)
        if args.check_first_s:
            part = args.dir / f"replay_{tag}_first{args.check_first_s:g}s.rrd"
            rp = run_replay(rec, part, extra + ["--end", str(args.check_first_s)])
            full, first = rows_before(out, args.check_first_s), rows_before(part, args.check_first_s)
            diff = {k: (full.get(k), first.get(k)) for k in set(full) | set(first) if full.get(k) != first.get(k)}
            print(f"  first {args.check_first_s:g} s: {len({e for e, _ in first})} entities, {sum(first.values())} rows "
                  f"(replay --end: {rp['wall_s']:.0f} s, {rp['peak_mb']:.0f} MB); full replay's first "
                  f"{args.check_first_s:g} s: {len({e for e, _ in full})} entities, {sum(full.values())} rows; "
                  f"{'identical' if not diff else f'{len(diff)} differ: ' + str(sorted(diff.items())[:5])}", flush=True)


if __name__ == "__main__":
    main()
