"""Lockstep real-time factor of the simulated SVH: a 10 s grasp (approach, close, lift, hold).

Usage: ``.venv/bin/python benchmarks/sim_hand_rtf.py [--seconds 10] [--repeats 3]``.
Prints the real-time factor (simulated seconds / wall seconds) of ``exograsp sim smoke``'s
grasp per object, with the driver called once per 10 ms cycle (the teleop rate) and once
per 1 ms cycle (a 1 kHz node loop); the best of ``--repeats`` runs (the machine is shared).
Target: ≥ 5x real time on 2 cores.
"""

from __future__ import annotations

import argparse

from sim_backend.cli import smoke_grasp


def bench(quick: bool):
    """Rows for ``exograsp bench``: lockstep RTF of the grasp (best of the repeats) against the 5x target."""
    from exograsp.bench import Row

    rows = []
    cases = [("sphere", 0.01)] if quick else [(o, p) for o in ("sphere", "glass") for p in (0.01, 0.001)]
    for obj, period_s in cases:
        runs = [smoke_grasp(obj, 1.0 if quick else 10.0, period_s=period_s) for _ in range(1 if quick else 3)]
        rows.append(Row(f"SimHand lockstep RTF, {obj}, {period_s * 1e3:.0f} ms cycle", max(r.real_time_factor for r in runs),
                        "x", "target", 5.0))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case; the best is reported (default 3)")
    args = parser.parse_args()
    print(f"{'object':<8}{'cycle':>8}{'RTF best':>10}{'RTF worst':>11}{'lift mm':>9}{'warnings':>10}")
    for obj in ("sphere", "glass"):
        for period_s in (0.01, 0.001):
            runs = [smoke_grasp(obj, args.seconds, period_s=period_s) for _ in range(args.repeats)]
            rtf = [r.real_time_factor for r in runs]
            print(f"{obj:<8}{period_s * 1e3:>6.0f}ms{max(rtf):>10.1f}{min(rtf):>11.1f}"
                  f"{runs[0].lift_m * 1e3:>9.1f}{sum(r.n_warnings for r in runs):>10d}", flush=True)


if __name__ == "__main__":
    main()
