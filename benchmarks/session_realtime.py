"""A real-time simulated session: low-level overruns and exo-sample → hand-command latency.

Runs ``exograsp session --sim --duration 30`` (recorder, hand, exo and teleop nodes as
separate processes on loopback), then prints, from the nodes' final loop statistics, the
1 kHz loops' overrun fractions, and, from the recording's STATUS messages (every latency
sample of the session), the latency p50 / p99.

Usage: ``.venv/bin/python benchmarks/session_realtime.py [--duration S] [--object NAME]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--object", default="glass")
    ap.add_argument("--rate-hz", type=float, default=None, help="teleop.rate_hz (default: the spec's)")
    args = ap.parse_args(argv)
    from recordings.reader import Recording
    from teleop.bus import topics

    import os

    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        cmd = [sys.executable, "-m", "exograsp", "session", "--sim", "--duration", str(args.duration),
               "--object", args.object, "--out", str(out), "--json"]
        if args.rate_hz is not None:
            cmd += ["--rate-hz", str(args.rate_hz)]
        print("running:", " ".join(cmd[2:]), flush=True)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.duration + 180)
        if proc.returncode != 0:
            print(proc.stdout, proc.stderr, sep="\n")
            return 1
        summary = next(json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{"))
        recording = next(out.glob("*.mcap"))
        print(f"recording: {recording.name} ({recording.stat().st_size / 1e6:.1f} MB)")
        failed = False
        for node in ("exo", "hand", "teleop"):
            rate = summary.get(f"{node}_rate") or {}
            cycles, overruns = rate.get("cycles") or 0, rate.get("overruns") or 0
            frac = overruns / cycles if cycles else float("nan")
            print(f"{node:6s} loop: {rate.get('rate_hz')} Hz, {cycles} cycles, {overruns} overruns "
                  f"({100 * frac:.2f} %), max period {1e3 * (rate.get('max_period_s') or float('nan')):.2f} ms")
            if not frac < 0.01:
                failed = True
        with Recording(recording) as rec:
            samples = []
            for _, msg in rec.messages([topics.STATUS]):
                samples += json.loads(msg.data).get("latency_samples_ms", [])
            counts = rec.message_counts
        lat = np.asarray(samples)
        print(f"exo sample -> hand command latency (recorded, n={lat.size}): "
              f"p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms")
        print("min observed port energy [mJ]:", summary.get("min_port_energy_mj"))
        print("messages recorded:", {k.removeprefix("exograsp/"): v for k, v in sorted(counts.items())})
        print(f"load average after: {os.getloadavg()[0]:.2f}")
        print("every node < 1 % overruns:", "yes" if not failed else "NO")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
