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


def run_session(duration_s: float, obj: str = "glass", rate_hz: float | None = None, out_dir: Path | None = None,
                sets: tuple[str, ...] = (), ready_timeout_s: float = 180.0) -> dict:
    """One ``exograsp session --sim`` run: {node: (rate_hz, cycles, overruns, max_period_s)}, latencies [ms],
    message counts, summary, load averages. ``out_dir``: where the session goes (kept, so later runs reuse
    the operator's calibration; default a temporary folder); ``sets``: extra ``--set KEY=VALUE`` items.
    A loaded machine starts processes slowly: the start-up handshake may take ``ready_timeout_s``."""
    if out_dir is None:
        with tempfile.TemporaryDirectory() as tmp:
            return run_session(duration_s, obj, rate_hz, Path(tmp), sets, ready_timeout_s)
    from recordings.reader import Recording
    from teleop.bus import topics

    out = Path(out_dir) / f"run{len(list(Path(out_dir).glob('run*')))}"
    cmd = [sys.executable, "-m", "exograsp", "session", "--sim", "--duration", str(duration_s),
           "--object", obj, "--out", str(out), "--calibration-dir", str(Path(out_dir) / "calibration"), "--json",
           "--set", f"process.ready_timeout_s={ready_timeout_s}"]
    cmd += [] if rate_hz is None else ["--rate-hz", str(rate_hz)]
    for item in sets:
        cmd += ["--set", item]
    load0 = os.getloadavg()[0]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 3 * ready_timeout_s + 120)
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
            "size_mb": recording.stat().st_size / 1e6, "name": recording.name, "load": (load0, os.getloadavg()[0])}


def _with_retry(run, attempts: int = 2):
    """``(result, attempt)``: ``run()``, tried again once when it fails (a start-up that timed out on a
    loaded machine); the last error propagates (the bench then lists this benchmark as failed)."""
    for attempt in range(1, attempts + 1):
        try:
            return run(), attempt
        except (RuntimeError, subprocess.TimeoutExpired, StopIteration) as exc:
            if attempt == attempts:
                raise
            print(f"session run failed, trying again: {exc}", file=sys.stderr)


#: The runs of ``bench``: label, teleop rate [Hz], where the teleop node runs (process.teleop_in).
RUNS = (("100 Hz teleop", 100.0, "auto"), ("1 kHz teleop", 1000.0, "auto"),
        ("1 kHz teleop in its own process", 1000.0, "own"))


def bench(quick: bool):
    """Rows for ``exograsp bench``: loop overruns of every node with the teleop node at 100 Hz (its own
    process, the default) and at 1 kHz (in the exo's loop, the default, and in a process of its own: the
    reference measured in the same run), the exo sample -> hand command latency beside the raw Zenoh loopback latency and the targets."""
    from exograsp.bench import Row

    rows = []
    with tempfile.TemporaryDirectory() as tmp:  # one operator calibration for every run
        for label, rate, teleop_in in RUNS:
            sets = (f'process.teleop_in="{teleop_in}"',)
            r, attempt = _with_retry(lambda rate=rate, sets=sets: run_session(3.0 if quick else 20.0, rate_hz=rate,
                                                                              out_dir=Path(tmp), sets=sets))
            load = f"load {r['load'][0]:.1f}->{r['load'][1]:.1f}" + (f", attempt {attempt}" if attempt > 1 else "")
            own = teleop_in == "own"
            for node, (hz, cycles, overruns, _) in r["nodes"].items():
                if own and node != "teleop":
                    continue
                ref = dict(ref_key=f"session_realtime:{RUNS[1][0]}: {node} loop overruns") if own else \
                    dict(ref_label="target", ref_value=1.0)
                rows.append(Row(f"{label}: {node} loop overruns", 100.0 * overruns / max(cycles, 1), "%",
                                note=f"{hz} Hz, {cycles} cycles, {load}", **ref))
            lat = r["latency_ms"]
            if not lat.size:
                raise RuntimeError(f"{label}: the recording holds no exo sample -> hand command latency")
            for q, target_ms in ((50, 1.0), (99, 3.0)):
                value = float(np.percentile(lat, q))
                figure = f"exo sample -> hand command latency p{q}"
                zenoh = f"bus_latency:Zenoh loopback one-way latency p{q}" + (" (process to process, 1 kHz)" if q == 50
                                                                               else "")
                ref_key = f"session_realtime:{RUNS[1][0]}: {figure}" if own else zenoh
                rows.append(Row(f"{label}: {figure}", value, "ms", ref_key=ref_key, note=f"n={lat.size}, {load}"))
                if rate == 1000.0 and not own:
                    rows.append(Row(f"{label}: latency p{q} against the target", value, "ms", "target", target_ms))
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
