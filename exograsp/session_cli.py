"""``exograsp session``: a teleoperation session, simulated or on hardware, recorded.

    exograsp session --sim --duration 20                     # real time, one process per node
    exograsp session --sim --lockstep --seed 3 --object sphere --out /tmp/rec
    exograsp session --sim --no-passivity --feedback-gain 2  # watch the port energy go negative

Real time starts ``exograsp record``, ``node hand``, ``node exo`` and ``node teleop`` as
processes on one Zenoh mesh and prints a status line; lockstep steps the same nodes in this
process on a simulated clock. Both write ``OUT/<session-id>.mcap`` and print how to replay
it. When the operator has no stored calibration, the virtual operator performs the
calibration routine first (see docs/session.md).

This is the app layer: it may import every package (``teleop`` must not import
``recordings``), so the recorder is injected into ``exograsp.session`` / ``exograsp.lockstep``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from exograsp import sim_scenario
from exograsp.sim_scenario import sim_damping_caps, sim_hand_factory, virtual_calibration  # noqa: F401 (re-exported)
from exograsp import node_cli
from teleop.errors import TeleopError


def register(subparsers) -> None:
    from teleop.bus import add_bus_arguments

    p = subparsers.add_parser("session", help="run a teleoperation session and record it",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", action="store_true", help="simulated devices (same as --exo sim --hand sim)")
    p.add_argument("--exo", default=None, metavar="DRIVER", help="exoskeleton driver (default sim)")
    p.add_argument("--hand", default=None, metavar="DRIVER", help="hand driver (default sim)")
    p.add_argument("--lockstep", action="store_true",
                   help="step every node in this process on a simulated clock (deterministic, fast)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="teleoperation time (default 20)")
    p.add_argument("--out", type=Path, default=Path("sessions"), metavar="DIR",
                   help="recording folder (default sessions/; node logs in DIR/<id>.logs)")
    p.add_argument("--seed", type=int, default=None, help="virtual operator seed (default 0)")
    p.add_argument("--object", default=None, metavar="NAME", help="object: sphere, glass or a mesh path")
    p.add_argument("--program", default=None, metavar="NAME",
                   help="virtual operator program (default: the object's, power_sphere or glass_wrap)")
    p.add_argument("--operator", default=None, help="operator id (names the calibration file)")
    p.add_argument("--calibration-dir", type=Path, default=None, metavar="DIR",
                   help="per-operator calibrations (default OUT/calibration)")
    p.add_argument("--config", type=Path, default=None, metavar="TOML",
                   help="TOML with a [session] table (and [session.teleop]); flags override it")
    p.add_argument("--rate-hz", type=float, default=None, help="teleop loop rate [Hz] (default 100)")
    p.add_argument("--feedback-gain", type=float, default=None, help="scale of the force reflection gains (1.0)")
    p.add_argument("--no-feedback", action="store_true", help="position teleoperation only, no force feedback")
    p.add_argument("--feedback-delay-ms", type=float, default=None, help="inject a delay on the force path [ms]")
    p.add_argument("--no-passivity", action="store_true", help="no passivity damping at the exo motors")
    p.add_argument("--no-record", action="store_true", help="do not write a recording")
    p.add_argument("--json", action="store_true", help="print the final summary as one JSON line")
    add_bus_arguments(p)
    p.set_defaults(func=run_session)
    _extend_device_nodes(node_cli.register(subparsers))


def _extend_device_nodes(group) -> None:
    """``node hand --grasp-approach S`` and ``node exo --seed N`` (the simulation's options
    the real-time session passes to its node processes), through the node hooks."""
    hand = group.device("hand")
    hand.parser.add_argument("--grasp-approach", type=float, default=None, metavar="S",
                             help="sim driver: place the wrist over the object and lower it to the grasp pose "
                                  "during the first S seconds (the operator's arm)")
    hand.add_hooks(_approach_hooks)
    exo = group.device("exo")
    exo.parser.add_argument("--seed", type=int, default=0,
                            help="sim driver with --program: offset of the program's seed (posture variations)")
    exo.add_hooks(_seed_hooks)


def _approach_hooks(args):
    if args.grasp_approach is None:
        return None
    if args.driver != "sim":
        raise TeleopError(f"--grasp-approach needs --driver sim, got --driver {args.driver}")
    return sim_scenario.approach_node_hooks(args.object or "sphere", args.grasp_approach)


def _seed_hooks(args):
    if not args.seed:
        return None
    if args.driver != "sim" or args.program is None:
        raise TeleopError(f"--seed {args.seed} needs --driver sim and --program NAME")
    return sim_scenario.seeded_exo_hooks(args.program, args.seed)


def session_config_from_args(args):
    from dataclasses import replace

    from exograsp.session import SessionConfig
    from teleop.teleop_node import with_overrides

    config = SessionConfig.from_toml(args.config) if args.config else SessionConfig()
    exo = args.exo or ("sim" if args.sim else None)
    hand = args.hand or ("sim" if args.sim else None)
    overrides = {
        "duration_s": args.duration, "seed": args.seed, "object_name": args.object, "program": args.program,
        "operator": args.operator, "exo_driver": exo, "hand_driver": hand,
        "calibration_dir": str(args.calibration_dir or args.out / "calibration"),
        "passivity": False if args.no_passivity else None,
    }
    config = replace(config, **{k: v for k, v in overrides.items() if v is not None})
    delay_s = None if args.feedback_delay_ms is None else args.feedback_delay_ms * 1e-3
    teleop = with_overrides(config.teleop, rate_hz=args.rate_hz, feedback_gain=args.feedback_gain,
                            feedback=False if args.no_feedback else None, feedback_delay_s=delay_s)
    return replace(config, teleop=teleop)


def _urdf_path() -> Path:
    """The SVH model attached to every recording (the replay animates it)."""
    from sim_backend.svh_model import urdf_path

    return Path(urdf_path())


def run_session(args) -> int:
    try:
        config = session_config_from_args(args)
        result_path = _run_lockstep(args, config) if args.lockstep else _run_realtime(args, config)
    except TeleopError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if result_path is not None:
        print(f"recording: {result_path}\nreplay it with:  exograsp replay {result_path}")
    return 0


def lockstep_session(config, **kwargs):
    """A ``LockstepSession`` with the simulation's parts injected (``sim_scenario``)."""
    from exograsp.lockstep import LockstepSession

    config = sim_scenario.resolve(config)
    return LockstepSession(config, **{**sim_scenario.lockstep_parts(config), **kwargs})


def _run_lockstep(args, config) -> Path | None:
    from recordings.recorder import Recorder, new_session_id

    path = None if args.no_record else args.out / f"{new_session_id()}.mcap"

    def recorder(bus, clock, metadata):
        args.out.mkdir(parents=True, exist_ok=True)
        return Recorder(bus, path, metadata, clock, urdf=_urdf_path())

    with lockstep_session(config, recorder_factory=None if path is None else recorder) as session:
        if session.calibrated_now:
            print(f"calibration stored: {config.calibration_path()}", file=sys.stderr)
        result = session.run(progress=sys.stderr.isatty())
    status = result.teleop_status
    _print_summary({
        "mode": "lockstep", "seed": config.seed, "object": config.object_name, "cycles": result.cycles,
        "min_port_energy_mj": [round(float(e) * 1e3, 4) for e in result.min_port_energy_j],
        "teleop_overruns": status.get("overruns"), "latency_ms": status.get("latency_ms"),
        "events": [e.get("kind") for e in result.events],
    }, as_json=args.json)
    return path


def _print_summary(summary: dict, as_json: bool) -> None:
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
    stale = [e for e in summary.get("watchdog_events", []) if e.get("expired")]
    if stale:
        print(f"  watchdog: {len(stale)} stale-stream events (see the recording's events)")
    if summary.get("events"):
        kinds = {k: summary["events"].count(k) for k in dict.fromkeys(summary["events"])}
        print("  events: " + ", ".join(f"{k} x{n}" for k, n in kinds.items()))


def realtime_session(config, out_dir: Path, record: bool = True, **kwargs):
    """A ``RealtimeSession`` with the simulation's parts injected (``sim_scenario``) and
    ``exograsp record`` as recorder."""
    from recordings.recorder import new_session_id
    from exograsp.session import RealtimeSession

    config = sim_scenario.resolve(config)
    kwargs = {**sim_scenario.realtime_parts(config), **kwargs}
    if record:
        kwargs["recorder_argv"], kwargs["recording_path"] = recorder_process(out_dir)
    kwargs.setdefault("session_id", new_session_id())
    return RealtimeSession(config, out_dir=out_dir, **kwargs)


def _run_realtime(args, config) -> Path | None:
    from teleop.bus import bus_config_from_args

    session = realtime_session(config, args.out, record=not args.no_record, bus_config=bus_config_from_args(args))
    result = session.run()
    _print_summary(realtime_summary(result), as_json=args.json)
    return result.recording


def recorder_process(out_dir: Path):
    """``(recorder_argv(session_id, metadata_path), recording_path(session_id))`` for
    ``RealtimeSession``: ``exograsp record`` into ``out_dir`` with the hand URDF attached."""

    def recorder_argv(sid, metadata_path):
        return [sys.executable, "-m", "exograsp", "record", "--out", str(out_dir), "--session-id", sid,
                "--metadata", str(metadata_path), "--urdf", str(_urdf_path())]

    def recording_path(sid):
        return Path(out_dir) / f"{sid}.mcap"

    return recorder_argv, recording_path


def realtime_summary(result) -> dict:
    """The numbers of a real-time session: loop statistics per node, latency, energies."""
    out: dict = {"mode": "realtime", "died": result.died}
    for name, s in result.summaries.items():
        rate = s.get("rate") or {}
        if rate:
            out[f"{name}_rate"] = {k: rate.get(k) for k in ("rate_hz", "cycles", "overruns", "max_period_s")}
        if "passivity" in s:
            out["min_port_energy_mj"] = s["passivity"].get("min_energy_mj")
    samples = [x for st in result.statuses for x in st.get("latency_samples_ms", [])]
    if samples:
        import numpy as np

        a = np.asarray(samples)
        out["latency_ms"] = {"n": int(a.size), "p50": round(float(np.percentile(a, 50)), 3),
                             "p99": round(float(np.percentile(a, 99)), 3)}
    out["watchdog_events"] = [e for e in result.events if e.get("kind") == "watchdog"]
    return out
