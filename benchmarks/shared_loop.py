"""CPU per cycle of the shared exo + teleop loop (``--rate-hz 1000``) in a lockstep session.

In a real-time session at 1 kHz the teleop law runs inside the exo node's loop, so one
cycle costs the exo node's step (SimExo read and physics, passivity port, guard, command
path) plus the teleop node's step. This builds the same nodes in lockstep (glass, nominal
calibration, no recorder), times every step with ``time.thread_time`` and prints the mean
and percentiles per 1 ms cycle, per node and for the shared loop; ``--profile N`` runs it
again under cProfile and prints the top N by own time. Usage::

    PYTHONPATH=$PWD .venv/bin/python benchmarks/shared_loop.py [--duration 5] [--profile 25]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402


def _session(rate_hz: float):
    from exograsp.lockstep import LockstepSession
    from exograsp.spec_io import load_spec
    from teleop.calibration import Calibration

    spec = load_spec(values={"teleop.rate_hz": rate_hz, "recorder.enabled": False})
    return LockstepSession(spec, calibration=Calibration.nominal(), trace=False)


def timed_run(duration_s: float, rate_hz: float = 1000.0) -> dict[str, np.ndarray]:
    """Per node, the CPU time [s] of every ``step()`` of a ``duration_s`` lockstep run."""
    times: dict[str, list[float]] = {}
    with _session(rate_hz) as s:
        for node in s.nodes:
            times[node.name] = out = []
            step = node.step

            def timed(step=step, out=out, clock=time.thread_time):
                c0 = clock()
                step()
                out.append(clock() - c0)

            node.step = timed
        s.run(duration_s)
    return {k: np.asarray(v) for k, v in times.items()}


#: (label, file, function) of the parts of a cycle cProfile reports
PARTS = [("teleop step", "teleop_node.py", "step"), ("  force path (_reflect)", "teleop_node.py", "_reflect"),
         ("  hand_command", "laws.py", "hand_command"), ("exo node command path", "exo_node.py", "_command"),
         ("  passivity port filter", "ports.py", "filter"), ("    RLS update", "passivity.py", "update"),
         ("    PC control", "passivity.py", "control"), ("  guard", "safety.py", "torque_nm"),
         ("every inbox's fresh()", "node.py", "fresh"), ("sim read", "sim_exo.py", "_do_read"),
         ("sim advance", "sim_exo.py", "advance"), ("closure solves (sim + law)", "uhex_kinematics.py", "torque_jacobians"),
         ("  Newton", "uhex_kinematics.py", "_newton")]


def parts_ms(stats: pstats.Stats, cycles: int) -> list[tuple[str, float]]:
    """Cumulative time per cycle [ms] of each of ``PARTS``."""
    total = dict.fromkeys([label for label, _, _ in PARTS], 0.0)
    for (path, _line, name), (_cc, _nc, _tt, cumtime, _callers) in stats.stats.items():
        for label, file, function in PARTS:
            if path.endswith(file) and name == function:
                total[label] += cumtime
    return [(label, 1e3 * t / cycles) for label, t in total.items()]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds [s]")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="teleop rate [Hz]")
    ap.add_argument("--profile", type=int, default=0, metavar="N", help="then the top N functions of cProfile")
    args = ap.parse_args(argv)
    timed_run(0.3, args.rate_hz)  # warm-up: imports, caches
    t = timed_run(args.duration, args.rate_hz)
    n = min(len(t["exo"]), len(t["teleop"]))
    shared = t["exo"][:n] + t["teleop"][:n] if args.rate_hz == 1000.0 else t["exo"]
    print(f"lockstep {args.duration:g} s, teleop at {args.rate_hz:g} Hz: CPU per step [ms] (time.thread_time)")
    for name, x in [*t.items(), ("exo + teleop (shared loop)", shared)]:
        print(f"  {name:28s} mean {1e3 * x.mean():.4f}  p50 {1e3 * np.percentile(x, 50):.4f}  "
              f"p90 {1e3 * np.percentile(x, 90):.4f}  p99 {1e3 * np.percentile(x, 99):.4f}  ({x.size} steps)")
    print(f"  shared-loop cycles over 1 ms of CPU: {100.0 * np.mean(shared > 1e-3):.2f} %, "
          f"over 0.8 ms: {100.0 * np.mean(shared > 0.8e-3):.2f} %")
    if args.profile:
        prof = cProfile.Profile()
        with _session(args.rate_hz) as s:
            prof.enable()
            cycles = s.run(args.duration).cycles
            prof.disable()
        out = io.StringIO()
        stats = pstats.Stats(prof, stream=out)
        print(f"cProfile, {cycles} cycles, cumulative time per cycle [ms] (with the profiler's overhead):")
        for label, ms in parts_ms(stats, cycles):
            print(f"  {label:36s} {ms:.3f}")
        stats.sort_stats("tottime").print_stats(args.profile)
        print(f"the top {args.profile} by own time (divide by {cycles} for per cycle):")
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
