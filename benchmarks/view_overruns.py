"""Overruns of the session's loops with the live view on and off.

Usage: ``PYTHONPATH=$PWD .venv/bin/python benchmarks/view_overruns.py [--runs 3] [--duration 10]``

Runs ``exograsp session --sim --json`` ``--runs`` times without and with ``--view-save``
(the live view in its own process, writing an .rrd), alternating, and reports per node
(hand, exo: the 1 kHz low-level loops; teleop) the overrun share ``overruns / cycles`` in
percent, mean over the runs, and the difference on − off. The machine load
(``os.getloadavg``) is printed before and after: under a shared load the numbers are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

NODES = ("hand", "exo", "teleop")


def run(out: Path, duration_s: float, view: bool) -> dict:
    argv = [sys.executable, "-m", "exograsp", "session", "--sim", "--duration", str(duration_s), "--out", str(out),
            "--calibration-dir", str(out / "cal"), "--json", "--no-record"]
    if view:
        argv += ["--view-save", str(out / f"view_{len(list(out.glob('view_*')))}.rrd")]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=duration_s + 180)
    if proc.returncode:
        raise SystemExit(proc.stderr[-2000:])
    summary = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("{")))
    return {n: 100.0 * summary[f"{n}_rate"]["overruns"] / max(1, summary[f"{n}_rate"]["cycles"])
            for n in NODES if summary.get(f"{n}_rate")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--duration", type=float, default=10.0)
    args = p.parse_args()
    print(f"load average before: {os.getloadavg()}")
    shares = {False: [], True: []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.runs):
            for view in (False, True):
                shares[view].append(run(Path(tmp), args.duration, view))
                print(f"run {i} view={'on ' if view else 'off'}: " +
                      ", ".join(f"{n} {v:.2f} %" for n, v in shares[view][-1].items()), flush=True)
    for n in NODES:
        off = np.mean([s.get(n, np.nan) for s in shares[False]])
        on = np.mean([s.get(n, np.nan) for s in shares[True]])
        print(f"{n:7s} overruns: off {off:.2f} %, on {on:.2f} %, difference {on - off:+.2f} percentage points")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
