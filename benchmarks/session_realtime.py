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
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402


def run_session(duration_s: float, obj: str = "glass", rate_hz: float | None = None) -> dict:
    """One ``exograsp session --sim`` run: {node: (rate_hz, cycles, overruns, max_period_s)}, latencies [ms],
    message counts, summary."""
    from recordings.reader import Recording
    from teleop.bus import topics

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        cmd = [sys.executable, "-m", "exograsp", "session", "--sim", "--duration", str(duration_s),
               "--object", obj, "--out", str(out), "--json"] + ([] if rate_hz is None else ["--rate-hz", str(rate_hz)])
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 180)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[2:])} failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
        summary = next(json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{"))
        recording = next(out.glob("*.mcap"))
        nodes = {}
        for node in ("exo", "hand", "teleop"):
            rate = summary.get(f"{node}_rate") or {}
            nodes[node] = (rate.get("rate_hz"), rate.get("cycles") or 0, rate.get("overruns") or 0,
                           rate.get("max_period_s") or float("nan"))
        with Recording(recording) as rec:
            samples = []
            for _, msg in rec.messages([topics.STATUS]):
                samples += json.loads(msg.data).get("latency_samples_ms", [])
            counts = rec.message_counts
        return {"nodes": nodes, "latency_ms": np.asarray(samples, dtype=float), "counts": counts, "summary": summary,
                "size_mb": recording.stat().st_size / 1e6, "name": recording.name}


def bench(quick: bool):
    """Rows for ``exograsp bench``: loop rates and overruns at 100 Hz and 1 kHz, latency next to raw Zenoh's."""
    from exograsp.bench import Row

    rows = []
    for rate in (100.0, 1000.0):
        r = run_session(2.0 if quick else 20.0, rate_hz=rate)
        for node, (hz, cycles, overruns, _) in r["nodes"].items():
            rows.append(Row(f"session @ {rate:.0f} Hz teleop: {node} loop overruns", 100.0 * overruns / max(cycles, 1),
                            "%", "target", 1.0, note=f"{hz} Hz, {cycles} cycles"))
        lat = r["latency_ms"]
        if lat.size:
            rows.append(Row(f"session @ {rate:.0f} Hz: exo sample -> hand command latency p50",
                            float(np.percentile(lat, 50)), "ms", ref_key="bus_latency:Zenoh loopback one-way latency p50 "
                            "(process to process, 1 kHz)"))
            rows.append(Row(f"session @ {rate:.0f} Hz: exo sample -> hand command latency p99",
                            float(np.percentile(lat, 99)), "ms", ref_key="bus_latency:Zenoh loopback one-way latency p99"))
    return rows


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--object", default="glass")
    ap.add_argument("--rate-hz", type=float, default=None, help="teleop rate (default: the session's)")
    args = ap.parse_args(argv)
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    r = run_session(args.duration, args.object, args.rate_hz)
    print(f"recording: {r['name']} ({r['size_mb']:.1f} MB)")
    failed = False
    for node, (hz, cycles, overruns, max_period) in r["nodes"].items():
        frac = overruns / cycles if cycles else float("nan")
        print(f"{node:6s} loop: {hz} Hz, {cycles} cycles, {overruns} overruns "
              f"({100 * frac:.2f} %), max period {1e3 * max_period:.2f} ms")
        if not frac < 0.01:
            failed = True
    lat = r["latency_ms"]
    print(f"exo sample -> hand command latency (recorded, n={lat.size}): "
          f"p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms")
    print("min observed port energy [mJ]:", r["summary"].get("min_port_energy_mj"))
    print("messages recorded:", {k.removeprefix("exograsp/"): v for k, v in sorted(r["counts"].items())})
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print("every node < 1 % overruns:", "yes" if not failed else "NO")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
