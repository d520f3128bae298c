"""``exograsp emulate svh|uhex``: a device's side of its wire protocol, for the real drivers.

    exograsp emulate svh [--link /tmp/svh] [--sim --object glass --grasp-approach 0.5]
    exograsp emulate uhex --can-interface udp_multicast --can-channel 239.74.163.2 [--program power_sphere]

``svh`` opens a pseudo-terminal and prints its path (first line of stdout; ``--link``
also symlinks it); ``exograsp node hand --driver svh-serial --port PATH`` then
talks to it as to the hand. ``uhex`` joins a python-can bus as the exoskeleton, worn by
the virtual operator. Both run until SIGINT/SIGTERM or ``--duration`` and print their
counters as one JSON line at the end.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import threading

from exograsp.devices_cli import add_can_arguments

log = logging.getLogger("exograsp.emulate")


def register(subparsers) -> None:
    p = subparsers.add_parser("emulate", help="emulate the SVH (serial) or the U-HEx (CAN) for the real drivers",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="device", metavar="DEVICE", required=True)

    s = sub.add_parser("svh", help="the Schunk SVH on a pseudo-terminal")
    s.add_argument("--link", metavar="PATH", default=None, help="also symlink the pty at PATH (e.g. /tmp/svh)")
    s.add_argument("--seed", type=int, default=0, help="random finger start (where the hard stops lie)")
    s.add_argument("--speed-gain", type=float, default=4.0, metavar="PER_S",
                   help="finger speed: dwmx x this [ticks/s] (4: about the real hand; larger homes faster)")
    s.add_argument("--frame-time-ms", type=float, default=0.78, help="device time per frame [ms] (72 B at 921600 baud)")
    s.add_argument("--firmware", default="2.3", metavar="MAJOR.MINOR", help="firmware version it reports")
    s.add_argument("--sim", action="store_true", help="fingers from the MuJoCo hand (grasps simulated objects)")
    s.add_argument("--object", default=None, metavar="NAME", help="with --sim: the object on the table (sphere, glass, ...)")
    s.add_argument("--grasp-approach", type=float, default=None, metavar="S",
                   help="with --sim and --object: lower the wrist onto the object over S seconds")
    s.set_defaults(func=run_svh)

    u = sub.add_parser("uhex", help="the U-HEx exoskeleton on a CAN bus, worn by the virtual operator")
    add_can_arguments(u, required=True)
    u.add_argument("--program", default=None, metavar="NAME", help="the virtual operator's program (default: rest)")
    u.add_argument("--state-hz", type=float, default=500.0, help="state frames rate [Hz] (10 frames per sample)")
    u.set_defaults(func=run_uhex)
    for sp in (s, u):
        sp.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")


def _run_until_stopped(duration_s: float | None) -> None:
    stop = threading.Event()
    handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        stop.wait(duration_s)
    finally:
        for sig, h in handlers.items():
            signal.signal(sig, h)


def run_svh(args) -> int:
    import numpy as np

    from hardware.svh_serial import KinematicPlant, SvhEmulator, random_stops

    import sys

    # Hand the GIL over every 0.2 ms: the replies do not wait for the physics thread.
    sys.setswitchinterval(2e-4)
    major, _, minor = args.firmware.partition(".")
    lo, hi = random_stops(np.random.default_rng(args.seed))
    plant_kw = dict(speed_gain_per_s=args.speed_gain, seed=args.seed)
    if args.sim:
        plant = _sim_plant(args, lo, hi, plant_kw)
    else:
        if args.object or args.grasp_approach is not None:
            raise SystemExit("exograsp emulate svh: --object and --grasp-approach need --sim")
        plant = KinematicPlant(lo, hi, **plant_kw)
    with SvhEmulator(plant, link=args.link, frame_time_s=args.frame_time_ms * 1e-3,
                     firmware=(int(major), int(minor or 0)), seed=args.seed) as emu:
        print(args.link or emu.path, flush=True)
        log.info("SVH emulator on %s (firmware %s)", emu.path, args.firmware)
        _run_until_stopped(args.duration)
        print(json.dumps({"stopped": "svh", "path": emu.path, "replies": emu.replies,
                          "commands": dict(emu.device.commands), "rejected": dict(emu.device.rejected)}), flush=True)
    return 0


def _sim_plant(args, lo, hi, plant_kw):
    from exograsp.sim_scenario import WristApproach
    from exograsp.spec import ObjectSpec
    from hardware.clock import WallClock
    from sim_backend.objects import make_object
    from sim_backend.sim_hand import SimHand
    from sim_backend.svh_emulator_plant import SimHandPlant

    on_step = None
    if args.grasp_approach is not None:
        if not args.object:
            raise SystemExit("exograsp emulate svh: --grasp-approach needs --object")
        approach = WristApproach.for_object(ObjectSpec(name=args.object), WallClock(), args.grasp_approach)
        hand = SimHand(approach.hand_config(), obj=approach.obj)
        approach.driver, on_step = hand, approach
    else:
        hand = SimHand(obj=make_object(args.object) if args.object else None)
    hand.connect()
    hand.home()
    return SimHandPlant(hand, lo, hi, on_step=on_step, **plant_kw)


def run_uhex(args) -> int:
    from hardware.uhex_can import UHexEmulator
    from sim_backend.sim_exo import SimExo

    with UHexEmulator(SimExo(program=args.program), interface=args.can_interface, channel=args.can_channel,
                      bitrate=args.can_bitrate or 1_000_000, udp_port=args.can_udp_port or 0,
                      state_hz=args.state_hz) as emu:
        print(f"{args.can_interface} {args.can_channel}", flush=True)
        _run_until_stopped(args.duration)
        print(json.dumps({"stopped": "uhex", "commands": emu.commands, "rejects": dict(emu.rejects),
                          "command_timeouts": emu.command_timeouts}), flush=True)
    return 0
