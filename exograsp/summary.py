"""The final numbers of a session: what ``exograsp session`` prints (a few readable lines,
or one JSON line with ``--json``)."""

from __future__ import annotations

import json

import numpy as np


def print_summary(summary: dict, as_json: bool) -> None:
    """The session's final numbers: one JSON line (``--json``) or a few readable lines."""
    if as_json:
        print(json.dumps(summary))
        return
    print(f"session ({summary['mode']}) finished")
    for name in ("exo", "hand", "teleop"):
        rate = summary.get(f"{name}_rate")
        if rate and rate.get("cycles"):
            share = 100.0 * rate["overruns"] / rate["cycles"]
            print(f"  {name:7s} {rate['rate_hz']:7.1f} Hz  {rate['cycles']:7d} cycles  "
                  f"{rate['overruns']:5d} overruns ({share:.2f} %)  longest period {rate['max_period_s'] * 1e3:.1f} ms")
    if "cycles" in summary:
        print(f"  {summary['cycles']} low-level cycles, teleop overruns {summary.get('teleop_overruns')}")
    lat = summary.get("latency_ms")
    if isinstance(lat, dict) and lat.get("p50") is not None:
        print(f"  exo sample -> hand command latency: p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms")
    if summary.get("min_port_energy_mj") is not None:
        energies = ", ".join(f"{e:+.2f}" for e in summary["min_port_energy_mj"])
        print(f"  lowest passivity energy per port [mJ]: {energies}")
    died = summary.get("died")
    if died:
        print(f"  nodes that died: {died}")
    for name, r in (summary.get("restarts") or {}).items():
        print(f"  {name}: died {len(r['deaths'])} x, restarted {r['restarts']} x, "
              f"{'still down at the end' if r['down'] else 'up at the end'}")
    stale = [e for e in summary.get("watchdog_events", []) if e.get("expired")]
    if stale:
        print(f"  watchdog: {len(stale)} stale-stream events (see the recording's events)")
    if summary.get("spec"):
        print(f"  effective spec: {summary['spec']}")
    if summary.get("events"):
        kinds = {k: summary["events"].count(k) for k in dict.fromkeys(summary["events"])}
        print("  events: " + ", ".join(f"{k} x{n}" for k, n in kinds.items()))


def realtime_summary(result) -> dict:
    """The numbers of a real-time session: loop statistics per node, latency, energies."""
    out: dict = {"mode": "realtime", "died": result.died, "restarts": result.restarts}
    for name, s in result.summaries.items():
        rate = s.get("rate") or {}
        if rate:
            out[f"{name}_rate"] = {k: rate.get(k) for k in ("rate_hz", "cycles", "overruns", "max_period_s")}
        if "passivity" in s:
            out["min_port_energy_mj"] = s["passivity"].get("min_energy_mj")
    samples = [x for st in result.statuses for x in st.get("latency_samples_ms", [])]
    if samples:
        a = np.asarray(samples)
        out["latency_ms"] = {"n": int(a.size), "p50": round(float(np.percentile(a, 50)), 3),
                             "p99": round(float(np.percentile(a, 99)), 3)}
    out["watchdog_events"] = [e for e in result.events if e.get("kind") == "watchdog"]
    return out
