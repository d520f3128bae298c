"""Replay peak memory and time for long lockstep recordings (bounded-memory replay).

Usage: ``PYTHONPATH=$PWD .venv/bin/python benchmarks/replay_memory.py [--minutes 10 60] [--dir /tmp/exograsp_bench]``

For each length, a lockstep recording of the session traffic (``recordings.traffic``, 1,710
messages/s, an episode every 20 s) is generated once (kept in ``--dir``), then replayed to an
.rrd in a fresh process (``exograsp replay --save``); the child's peak RSS
(``ru_maxrss``) and wall time are reported, with the machine load (``os.getloadavg``).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from hardware.clock import SimClock
from recordings.keys import KeyEvents
from recordings.recorder import Recorder
from recordings.traffic import SessionTraffic, run_traffic
from sim_backend.svh_model import urdf_path
from teleop.bus import LocalBus

META = {"exograsp.session": {"id": "bench"}, "object": {"name": "sphere", "radius_m": "0.04"}}


def generate(path: Path, minutes: float) -> None:
    clock = SimClock()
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--minutes", type=float, nargs="+", default=[10.0, 60.0])
    p.add_argument("--dir", type=Path, default=Path("/tmp/exograsp_bench"))
    args = p.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    print(f"load average at start: {os.getloadavg()}")
    for minutes in args.minutes:
        rec = args.dir / f"lockstep_{minutes:g}min.mcap"
        if not rec.exists():
            t0 = time.perf_counter()
            generate(rec, minutes)
            print(f"generated {rec} ({rec.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t0:.0f} s")
        out = args.dir / f"replay_{minutes:g}min.rrd"
        out.unlink(missing_ok=True)
        t0 = time.perf_counter()
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        proc = subprocess.run([sys.executable, "-m", "exograsp", "replay", str(rec), "--save", str(out)],
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # max over children so far
        if proc.returncode:
            print(proc.stderr[-2000:])
            raise SystemExit(proc.returncode)
        note = "" if peak_mb > before / 1024 else " (bounded by an earlier child's peak)"
        print(f"{minutes:g} min: replay {wall:.0f} s, peak RSS {peak_mb:.0f} MB{note}, rrd "
              f"{out.stat().st_size / 1e6:.0f} MB; load {os.getloadavg()}")
        print("  " + proc.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
