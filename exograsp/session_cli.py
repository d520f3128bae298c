"""``exograsp session``: a teleoperation session, simulated or on hardware, recorded.

    exograsp session --sim --duration 20                     # real time, one process per node
    exograsp session --sim --lockstep --seed 3 --object sphere --out /tmp/rec
    exograsp session --sim --set 'teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]'
    exograsp session --config sessions/<id>.spec.toml        # the same session again

Every setting comes from the session spec: the --config file, then the shorthand flags
below, then each --set (see 'exograsp spec show' for all of them). Real time starts
'exograsp record' and 'exograsp node hand|exo|teleop' as processes on one Zenoh mesh and
prints a status line every few seconds; --lockstep steps the same nodes in this process on
a simulated clock. Both write OUT/<id>.mcap and OUT/<id>.spec.toml (the effective spec),
then print a short summary (--json: one JSON line) and how to replay the recording. When
the operator has no stored calibration, the virtual operator performs the calibration
routine first (see docs/session.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from exograsp.devices_cli import CAN_SHORTHANDS, add_can_arguments
from exograsp.node_cli import add_spec_arguments, bus_sets
from exograsp.summary import print_summary

#: Shorthand flag → the spec key it sets (``--flag VALUE`` is ``--set KEY=VALUE``).
SHORTHANDS = {
    "duration": "session.duration_s", "seed": "session.seed", "object": "scenario.object.name",
    "program": "scenario.program", "operator": "operator.id", "calibration_dir": "operator.calibration_dir",
    "exo": "exo.driver", "hand": "hand.driver", "rate_hz": "teleop.rate_hz", "feedback_gain": "teleop.feedback_gain",
    "hand_port": "hand.options.port", **CAN_SHORTHANDS,
    "packet_loss": "teleop.feedback_loss",
}


def register(subparsers) -> None:
    p = subparsers.add_parser("session", help="run a teleoperation session and record it",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lockstep", action="store_true",
                   help="step every node in this process on a simulated clock (deterministic, fast)")
    p.add_argument("--out", type=Path, default=Path("sessions"), metavar="DIR",
                   help="where OUT/<id>.mcap, OUT/<id>.spec.toml and the node logs OUT/<id>.logs go (sessions/)")
    p.add_argument("--json", action="store_true", help="print the final summary as one JSON line")
    add_spec_arguments(p)
    v = p.add_argument_group("live view (a separate 'exograsp view' process on the bus, real-time sessions)")
    v = v.add_mutually_exclusive_group()
    v.add_argument("--view", action="store_true", help="spawn the Rerun viewer with the live view")
    v.add_argument("--view-serve", action="store_true", help="serve the live view to a web browser")
    v.add_argument("--view-save", type=Path, default=None, metavar="FILE.rrd", help="write the live view to FILE.rrd")
    g = p.add_argument_group("shorthands (each is one --set)")
    g.add_argument("--sim", action="store_true", help="simulated devices: exo.driver and hand.driver = sim (default)")
    g.add_argument("--exo", default=None, metavar="DRIVER", help="exo.driver")
    g.add_argument("--hand", default=None, metavar="DRIVER", help="hand.driver")
    g.add_argument("--hand-port", default=None, metavar="DEV",
                   help="hand.options.port (svh-serial): the hand's serial port, e.g. /dev/ttyUSB0")
    add_can_arguments(g)
    g.add_argument("--duration", type=float, default=None, metavar="S", help="session.duration_s (20)")
    g.add_argument("--seed", type=int, default=None, help="session.seed of the virtual operator (0)")
    g.add_argument("--object", default=None, metavar="NAME", help="scenario.object.name: sphere, glass or a mesh path")
    g.add_argument("--program", default=None, metavar="NAME", help="scenario.program (default: the object's)")
    g.add_argument("--operator", default=None, metavar="ID", help="operator.id (names the calibration file)")
    g.add_argument("--calibration-dir", default=None, metavar="DIR",
                   help="operator.calibration_dir (default OUT/calibration unless the spec gives one)")
    g.add_argument("--rate-hz", type=float, default=None, help="teleop.rate_hz (100; up to 1000)")
    g.add_argument("--feedback-gain", type=float, default=None, help="teleop.feedback_gain (1.0)")
    g.add_argument("--no-feedback", action="store_true", help="teleop.feedback = false: position teleoperation only")
    g.add_argument("--feedback-delay-ms", type=float, default=None, help="teleop.feedback_delay_s, in ms")
    g.add_argument("--packet-loss", type=float, default=None, metavar="P",
                   help="teleop.feedback_loss: each force-path packet is lost with probability P (0)")
    g.add_argument("--no-passivity", action="store_true", help="teleop.passivity.enabled = false (still observed)")
    g.add_argument("--two-port", action="store_true",
                   help="teleop.passivity.two_port = true: the exo <-> hand channel's two-port controller, its "
                        "energy exchange through the feedback delay and loss")
    g.add_argument("--no-record", action="store_true", help="recorder.enabled = false")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="bus.connect (repeatable)")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="bus.listen (repeatable)")
    p.set_defaults(func=run_session)


def shorthand_sets(args) -> list[str]:
    """The shorthand flags of ``args`` as ``--set`` items, in a fixed order."""
    sets = [f"{key}={json.dumps(v)}" for flag, key in SHORTHANDS.items() if (v := getattr(args, flag, None)) is not None]
    if args.sim:
        sets += [f"{k}.driver=\"sim\"" for k in ("exo", "hand") if getattr(args, k) is None]
    if args.feedback_delay_ms is not None:
        sets.append(f"teleop.feedback_delay_s={args.feedback_delay_ms * 1e-3!r}")
    sets += [s for flag, s in (("no_feedback", "teleop.feedback=false"), ("no_passivity", "teleop.passivity.enabled=false"),
                               ("two_port", "teleop.passivity.two_port=true"), ("no_record", "recorder.enabled=false")) if getattr(args, flag)]
    return sets + bus_sets(args)


def spec_from_args(args):
    """The session's spec: ``--config`` file, OUT/calibration unless it names a dir, the
    shorthands, then ``--set``."""
    from exograsp.spec_io import load_spec, read_spec_data

    data = read_spec_data(args.spec)
    data.setdefault("operator", {}).setdefault("calibration_dir", str(args.out / "calibration"))
    return load_spec(data=data, sets=[*shorthand_sets(args), *args.sets])


def run_session(args) -> int:
    from teleop.errors import TeleopError

    try:
        spec = spec_from_args(args)  # every error in the spec is found here, before any process starts
        if args.lockstep and view_args(args) is not None:
            raise TeleopError("--view/--view-serve/--view-save need a real-time session (drop --lockstep); "
                              "replay a lockstep recording with 'exograsp replay' instead")
        if spec.bus.secure and not args.lockstep:
            raise TeleopError(f"bus.secure = {spec.bus.secure!r}: a real-time session is refused in a secured "
                              "deployment: it starts, acknowledges and restarts the nodes over "
                              "exograsp/session/control, which there only the teleop identity (the router) may "
                              "publish; start it by hand instead: 'exograsp node teleop --secure DIR --ack "
                              "hand,exo,recorder', then 'exograsp node hand|exo --secure DIR --wait-ack' and "
                              "'exograsp record --secure DIR' (docs/deployment.md)")
        recording = _run_lockstep(args, spec) if args.lockstep else _run_realtime(args, spec)
    except TeleopError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if recording is not None:
        print(f"recording: {recording}\nreplay it with:  exograsp replay {recording}")
    return 0


def _run_lockstep(args, spec) -> Path | None:
    from exograsp.lockstep import LockstepSession
    from exograsp.paths import session_paths
    from exograsp.session import prepare
    from exograsp.sim_scenario import virtual_calibration
    from exograsp.spec_io import write_spec
    from recordings.recorder import Recorder, new_session_id
    from sim_backend.svh_model import urdf_path

    paths = session_paths(args.out, new_session_id())
    spec, calibration, calibrated_now = prepare(spec, virtual_calibration if spec.exo.driver == "sim" else None)
    # (prepared here, not in LockstepSession, so that the spec file is written first)
    if calibrated_now:
        print(f"calibration stored: {spec.operator.calibration_dir}/{spec.operator.id}.toml", file=sys.stderr)
    write_spec(spec, paths.spec)

    def recorder(bus, clock, metadata):
        return Recorder(bus, paths.recording, metadata, clock, urdf=urdf_path() if spec.recorder.attach_urdf else None)

    factory = recorder if spec.recorder.enabled else None
    with LockstepSession(spec, recorder_factory=factory, calibration=calibration) as session:
        result = session.run(progress=sys.stderr.isatty())
    status = result.teleop_status
    print_summary({
        "mode": "lockstep", "seed": spec.session.seed, "object": spec.scenario.object.name, "cycles": result.cycles,
        "min_port_energy_mj": [round(float(e) * 1e3, 4) for e in result.min_port_energy_j],
        "teleop_overruns": status.get("overruns"), "latency_ms": status.get("latency_ms"),
        "events": [e.get("kind") for e in result.events], "spec": str(paths.spec),
    }, as_json=args.json)
    return paths.recording if spec.recorder.enabled else None


def view_args(args) -> list[str] | None:
    """The 'exograsp view' options of --view / --view-serve / --view-save (None: no view)."""
    if getattr(args, "view_save", None) is not None:
        return ["--save", str(args.view_save)]
    if getattr(args, "view_serve", False):
        return ["--serve"]
    return [] if getattr(args, "view", False) else None


def _run_realtime(args, spec) -> Path | None:
    from exograsp.session import RealtimeSession
    from exograsp.sim_scenario import virtual_calibration
    from exograsp.summary import realtime_summary
    from recordings.recorder import new_session_id

    session = RealtimeSession(spec, out_dir=args.out, session_id=new_session_id(),
                              calibrate=virtual_calibration if spec.exo.driver == "sim" else None,
                              view_args=view_args(args))
    result = session.run()
    print_summary({**realtime_summary(result), "spec": str(result.spec_path)}, as_json=args.json)
    return result.recording
