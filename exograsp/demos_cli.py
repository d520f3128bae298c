"""``exograsp demos taxonomy``: the command of ``exograsp.demos`` (see its docstring)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from sim_backend.postures import TAXONOMY_OBJECTS


def register(subparsers) -> None:
    p = subparsers.add_parser("demos", help="record demonstration sets with the virtual operator",
                              description="Demonstration sets recorded through the teleop loop.")
    sub = p.add_subparsers(dest="demos_command", metavar="SET", required=True)
    t = sub.add_parser("taxonomy", help="the 26 SVH-feasible Feix grasps and 5 open configurations, one recording each",
                       description=_demos_doc(), formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder of the recordings (and reach.json)")
    t.add_argument("--lockstep", action="store_true",
                   help="step the nodes in this process on a simulated clock (deterministic, as fast as the "
                        "CPU allows); default: real time, one process per node, each posture for its worst-case time")
    t.add_argument("--seed", type=int, default=0, help="offset of the program's seed (posture variations; default 0)")
    t.add_argument("--only", nargs="+", metavar="POSTURE", help="only these postures (names, labels or Feix ids)")
    t.add_argument("--objects", type=Path, default=TAXONOMY_OBJECTS, metavar="TOML",
                   help="posture -> object table (default: sim_backend/postures/taxonomy_objects.toml)")
    t.add_argument("--no-free-air-retry", action="store_true",
                   help="do not redo in free air a grasp that was not marked on its object")
    t.add_argument("--spec", type=Path, default=None, metavar="TOML",
                   help="session spec of every posture's session (program, object, calibration folder: set here)")
    t.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec value, e.g. teleop.feedback_gain=2 (repeatable)")
    t.add_argument("--json", action="store_true", help="print reach.json's summary as one JSON line")
    t.set_defaults(func=_cmd_taxonomy)


def _cmd_taxonomy(args) -> int:
    from exograsp.demos import DemoError, run_taxonomy
    from sim_backend.errors import SimError
    from teleop.errors import TeleopError

    t0 = time.perf_counter()
    try:
        runs = run_taxonomy(args.out, seed=args.seed, only=args.only, progress=sys.stderr.isatty(),
                            objects_path=args.objects, free_air_retry=not args.no_free_air_retry,
                            spec_path=args.spec, sets=args.sets, realtime=not args.lockstep)
    except (DemoError, SimError, TeleopError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    summary = reach_summary(runs, time.perf_counter() - t0)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{'posture':34s}{'object':48s}{'outcome':>10s}{'max |q-q*|':>12s}")
        for r in runs:
            e = r.error_rad
            err = "-" if e is None else f"{np.degrees(np.max(np.abs(e))):.1f} deg"
            where = r.object if not r.object_attempt else f"free air ({r.object_attempt['outcome']} on {r.object_attempt['object']})"
            print(f"{r.label:34s}{where[:47]:48s}{r.outcome:>10s}{err:>12s}")
        print(f"{summary['marked']}/{summary['postures']} postures marked in {summary['wall_s']:.0f} s; "
              f"export them with: exograsp export {args.out} --out DEMO")
    return 0 if summary["marked"] == summary["postures"] else 1


def reach_summary(runs: list, wall_s: float) -> dict:
    """Counts over the ``PostureRun``s and the joint errors [deg] over the marked postures (median and max of max |q - q*|)."""
    errs = [float(np.degrees(np.max(np.abs(r.error_rad)))) for r in runs if r.marked]
    return {"postures": len(runs), "marked": sum(r.marked for r in runs), "wall_s": round(wall_s, 1),
            "failed": [r.label for r in runs if not r.marked],
            "on_object": [r.label for r in runs if r.marked and r.object != "free air"],
            "free_air_after_object_failed": [r.label for r in runs if r.object_attempt],
            "median_max_error_deg": round(float(np.median(errs)), 2) if errs else None,
            "max_error_deg": round(max(errs), 2) if errs else None}


def _demos_doc() -> str:
    import exograsp.demos

    return exograsp.demos.__doc__
