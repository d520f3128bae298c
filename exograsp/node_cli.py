"""``exograsp node NAME --spec FILE``: run one node of a session in real time on the bus.

    exograsp node hand --spec sessions/20261215-101500-ab12cd.spec.toml
    exograsp node exo --spec session.toml --set teleop.passivity.enabled=false
    exograsp node teleop --set 'teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]'
    exograsp node exo --with-teleop --spec FILE    # the exo and the teleop law in one 1 kHz loop

The node is built from the session spec by ``exograsp.build.build_nodes(only=NAME)``, the
same builder lockstep uses. It reports READY on the bus (with the configs it built) until
acknowledged on exograsp/session/control ({"ack": ["hand"]}); with --wait-ack (how
'exograsp session' starts its nodes) its loop starts only then. SIGINT or SIGTERM stops the loop; the node then
zeroes/holds its device, disconnects the driver, closes the bus, prints its final counters
as one JSON line and exits 0 (2 with a one-line error for a bad spec or driver).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import signal
import sys
import threading
import time
from dataclasses import replace

from exograsp.devices_cli import CAN_SHORTHANDS, add_can_arguments
from exograsp.spec import NODE_NAMES

log = logging.getLogger("exograsp.node")

NODE_HELP = {
    "hand": "the Schunk SVH hand node: hand states out, channel targets in",
    "exo": "the U-HEx exoskeleton node: operator joints out, actuator torques in, passivity at the ports",
    "teleop": "the bilateral teleop node: mapping, force reflection, null-space torques, watchdogs",
}


def add_spec_arguments(parser: argparse.ArgumentParser, flag: str = "--config") -> None:
    """``FLAG FILE`` (a session spec TOML) and ``--set KEY=VALUE`` (repeatable)."""
    g = parser.add_argument_group("session spec (see 'exograsp spec show' and docs/spec.md)")
    g.add_argument(flag, dest="spec", default=None, metavar="FILE.toml",
                   help="session spec file (default: the built-in defaults)")
    g.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="change one setting: dotted key, TOML value, e.g. teleop.rate_hz=200 or "
                        "'teleop.force_reflection.gain=[0.0, 0.3, 0.3, 0.3, 0.3]' (repeatable; after the file)")


def register(subparsers) -> None:
    p = subparsers.add_parser("node", help="run one node of a session (hand, exo or teleop) on the bus",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="node_kind", metavar="NAME", required=True)
    for name in NODE_NAMES:
        sp = kinds.add_parser(name, help=NODE_HELP[name],
                              description=f"Run {NODE_HELP[name]} (topics: docs/bus.md; settings: docs/spec.md).")
        add_spec_arguments(sp, "--spec")
        sp.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                        help="stop after S seconds (default: run until SIGINT/SIGTERM)")
        sp.add_argument("--wait-ack", action="store_true",
                        help="start the loop only once acknowledged on exograsp/session/control "
                             "('exograsp session' starts its nodes so, after its recorder hears them)")
        sp.add_argument("--loop-fifo-priority", type=fifo_priority, default=0, metavar="N",
                        help="run the loop thread under the real-time SCHED_FIFO policy at priority N (1-99) from "
                             "when the loop starts; start-up (loading models, opening the bus) and every other thread stay "
                             "at the normal policy ('exograsp session' passes process.*_fifo_priority; needs root "
                             "or CAP_SYS_NICE, else a warning and the normal policy; default 0: normal)")
        g = sp.add_argument_group("bus (shorthands for --set bus.connect/bus.listen/bus.secure)")
        g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="connect to a peer or router, e.g. tcp/192.168.1.10:7447 (repeatable)")
        g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       help="listen for peers, e.g. tcp/0.0.0.0:7447 (repeatable)")
        g.add_argument("--secure", default=None, metavar="DIR",
                       help=f"a secured deployment ('exograsp secure init DIR'): use DIR/{name}.json5 "
                            "(docs/deployment.md)")
        g = sp.add_argument_group("shorthands (each is one --set)")
        g.add_argument("--rate-hz", type=float, default=None, metavar="HZ", help=f"{name}.rate_hz")
        if name != "teleop":
            g.add_argument("--driver", default=None, metavar="NAME",
                           help=f"{name}.driver, a registered driver name: {', '.join(_driver_names(name))}")
            g.add_argument("--publish-hz", type=float, default=None, metavar="HZ", help=f"{name}.publish_hz (states)")
        if name == "hand":
            g.add_argument("--object", default=None, metavar="NAME",
                           help="scenario.object.name (sim driver): sphere, glass or a mesh path")
            g.add_argument("--port", default=None, metavar="DEV",
                           help="hand.options.port (svh-serial driver): /dev/ttyUSB0, /dev/svh, a pty")
        if name == "exo":
            g.add_argument("--with-teleop", action="store_true",
                           help="also run the teleop node in this process, stepped right after the exo in the "
                                "same loop (how 'exograsp session' runs a teleop node at the exo's rate: process.teleop_in)")
            g.add_argument("--program", default=None, metavar="NAME", help="scenario.program (sim driver)")
            g.add_argument("--seed", type=int, default=None, help="session.seed: offset of the program's seed")
            g.add_argument("--no-passivity", action="store_true",
                           help="teleop.passivity.enabled = false (the port energy is still observed)")
            add_can_arguments(g)
        if name == "teleop":
            g.add_argument("--feedback-gain", type=float, default=None, help="teleop.feedback_gain")
            sp.add_argument("--ack", type=node_list, default=(), metavar="NODES",
                            help="start a deployment by hand (what 'exograsp session' does): wait for the READY "
                                 "of NODES (comma-separated, of hand,exo,recorder), and with 'recorder' until it "
                                 "hears them, acknowledge them, start a sim exo's operator, then run; the one way "
                                 "to start nodes run with --wait-ack in a secured deployment (docs/deployment.md)")
        sp.set_defaults(func=run_node)


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text}")
    return value


def node_list(text: str) -> tuple[str, ...]:
    """argparse type: comma-separated names of hand, exo, recorder."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    wrong = [n for n in names if n not in ("hand", "exo", "recorder")]
    if wrong or not names:
        raise argparse.ArgumentTypeError(f"expected names among hand,exo,recorder, got {text!r}")
    return names


def _driver_names(kind: str) -> list[str]:
    from hardware.registry import exo_driver_names, hand_driver_names

    return hand_driver_names() if kind == "hand" else exo_driver_names()


def node_sets(args) -> list[str]:
    """The shorthand flags of ``node NAME`` as ``--set`` items."""
    name = args.node_kind
    keys = {"rate_hz": f"{name}.rate_hz", "driver": f"{name}.driver", "publish_hz": f"{name}.publish_hz",
            "object": "scenario.object.name", "program": "scenario.program", "seed": "session.seed",
            "feedback_gain": "teleop.feedback_gain", "port": "hand.options.port", **CAN_SHORTHANDS}
    sets = [f"{key}={json.dumps(v)}" for flag, key in keys.items() if (v := getattr(args, flag, None)) is not None]
    return sets + (["teleop.passivity.enabled=false"] if getattr(args, "no_passivity", False) else [])


def bus_sets(args) -> list[str]:
    """``--connect``/``--listen``/``--secure`` as ``--set bus.connect=[...]`` items (none when not given)."""
    return [f"bus.{k}={json.dumps(v)}" for k in ("connect", "listen", "secure") if (v := getattr(args, k, None))]


def low_level_gil_switch(interval_s: float = 2e-4) -> None:
    """Make the interpreter hand the GIL over every ``interval_s`` (default 0.2 ms): the bus
    callback threads then delay a 1 kHz loop by at most that much, not by a whole period."""
    sys.setswitchinterval(interval_s)


#: The niceness of a real-time node's other threads (normal policy, a high weight).
HELPER_NICE = -10


def fifo_priority(text: str) -> int:
    """``--loop-fifo-priority``: an integer 0-99 (0: the normal policy)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"expected an integer 0-99 (0: the normal policy), got {text!r}")
    return value


def loop_real_time(priority: int) -> bool:
    """Put the calling thread (the loop's) under ``SCHED_FIFO`` ``priority``; False, with a
    warning on stderr, where the system refuses it (the loop then runs at the normal policy)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread
    except OSError as exc:
        print(f"warning: cannot raise the priority of the loop thread to SCHED_FIFO {priority}: {exc}",
              file=sys.stderr, flush=True)
        return False
    return True


def helper_threads_off_the_loop() -> int:
    """Move every other thread of this real-time process (Zenoh's, created at ``zenoh.open``)
    off the loop's way: onto any CPU (a session pins a 1 kHz node to one, where they would
    queue behind the loop) and, when the loop runs under a real-time policy, to the normal
    policy at niceness ``HELPER_NICE`` (threads of a process started under ``SCHED_FIFO``
    inherit it). At the loop's own priority a thread taking in a message flood runs to the
    end before the loop gets its CPU back; at any real-time priority a flood makes it use the
    kernel's real-time budget (95 % of each CPU) and the throttling then stalls the loop too.
    Niced, it still wins the CPU against normal processes quickly (while it holds a lock the
    loop's next ``put`` needs). Returns how many threads were changed."""
    me, changed = threading.get_native_id(), 0
    real_time = _real_time_scheduled()
    everywhere = set(range(os.cpu_count() or 1))
    unpin = os.sched_getaffinity(0) != everywhere
    for tid in map(int, os.listdir("/proc/self/task")):
        if tid == me:
            continue
        try:
            touched = False
            if unpin:
                os.sched_setaffinity(tid, everywhere)
                touched = True
            if real_time and (os.sched_getscheduler(tid) != os.SCHED_OTHER
                              or os.getpriority(os.PRIO_PROCESS, tid) != HELPER_NICE):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                os.setpriority(os.PRIO_PROCESS, tid, HELPER_NICE)
                touched = True
            changed += int(touched)
        except OSError:  # the thread ended meanwhile
            continue
    return changed


def _real_time_scheduled() -> bool:
    """This process runs under ``SCHED_FIFO`` or ``SCHED_RR`` (as 'exograsp session' starts nodes)."""
    policy = getattr(os, "sched_getscheduler", None)
    return policy is not None and policy(0) in (os.SCHED_FIFO, os.SCHED_RR)


def run_node(args) -> int:
    """``exograsp node NAME``: build node NAME of the spec and run it until stopped."""
    from exograsp.spec_io import load_spec
    from hardware.errors import HardwareError
    from teleop.errors import TeleopError

    name = args.node_kind
    try:
        spec = load_spec(args.spec, [*node_sets(args), *bus_sets(args), *args.sets])
        names = (name, "teleop") if getattr(args, "with_teleop", False) else (name,)
        return _serve(names, spec, args.duration, args.wait_ack, getattr(args, "ack", ()), args.loop_fifo_priority)
    except (TeleopError, HardwareError, ValueError, ImportError) as exc:
        print(f"exograsp node {name}: error: {exc}", file=sys.stderr)
        return 2


def acknowledge(bus, me: str, names: tuple[str, ...], timeout_s: float, sim_exo: bool) -> None:
    """Start nodes ``names`` as a session does: once each reported READY (and the recorder,
    when named, hears them and ``me``), acknowledge them and ``me``; then ask a sim exo's
    operator to start (until it answers, at most 5 s). ``TeleopError`` after ``timeout_s``."""
    from teleop.bus.handshake import ReadyBoard
    from teleop.errors import TeleopError

    board = ReadyBoard(bus)
    want = set(names) - {"recorder"}

    def ready(r: dict) -> bool:
        return set(names) <= set(r) and ("recorder" not in names or
                                         want | {me} <= set(r["recorder"].get("heard", ())))
    try:
        if not board.wait_for(ready, timeout_s):
            raise TeleopError(f"--ack: no READY from {', '.join(sorted(set(names) - set(board.ready)))} (or the "
                              f"recorder did not hear them) within process.ready_timeout_s = {timeout_s:g} s")
        board.ack([*names, me])
        log.info("node %s: acknowledged %s", me, ", ".join(names))
        t_end = time.monotonic() + 5.0
        while sim_exo and "exo" in names and "operator" not in board.ready and time.monotonic() < t_end:
            board.command(start_operator=True)
            board.wait_for(lambda r: "operator" in r, 0.2)
    finally:
        board.close()


def _serve(names: tuple[str, ...], spec, duration_s: float | None, wait_ack: bool = False,
           ack: tuple[str, ...] = (), loop_fifo_priority: int = 0) -> int:
    """Build the nodes ``names`` (one, or the exo and the teleop node) and step them in one
    real-time loop, in that order, until stopped; one summary line per node. With ``ack``
    (node names) this process acknowledges them as a session would (``acknowledge``); with
    ``loop_fifo_priority`` > 0 the loop thread goes ``SCHED_FIFO`` when the loop starts."""
    from exograsp.build import build_nodes
    from hardware.clock import WallClock
    from teleop.bus import ZenohBus
    from teleop.bus.handshake import Announcer
    from teleop.runner import run_realtime

    low_level_gil_switch()  # every node runs a 1 kHz loop next to its bus callbacks
    clock, stop = WallClock(spin_s=0.0 if _real_time_scheduled() else 2e-4), threading.Event()
    label = "+".join(names)

    def on_signal(signum, frame) -> None:
        log.info("node %s: %s received, stopping", label, signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with ZenohBus(replace(spec.bus, identity=names[0])) as bus:  # identity: the --secure file
            built = build_nodes(spec, bus, clock, only=names)
            nodes = [built.nodes[n] for n in names]
            configs = built.configs()
            announcers = [Announcer(bus, n, lambda n=n: {"configs": configs[n]}) for n in names]
            for n in names:
                log.info("node %s: %s", n, configs[n]["node"])
            try:  # the session acknowledges once its recorder hears us: then the loop starts
                if ack:
                    acknowledge(bus, names[0], ack, spec.process.ready_timeout_s, spec.exo.driver == "sim")
                while wait_ack and not (all(a.acked.wait(0.1) for a in announcers) or stop.is_set()):
                    pass
                print(json.dumps({"node": label, "event": "ready"}), flush=True)
                if loop_fifo_priority > 0 and loop_real_time(loop_fifo_priority):
                    clock.spin_s = 0.0  # a SCHED_FIFO thread wakes on time (hardware.clock.WallClock)
                log.info("node %s: %d helper threads below the loop", label, helper_threads_off_the_loop())
                stats = run_realtime(nodes, stop, duration_s=duration_s, clock=clock, on_cycle=built.on_cycle)
            finally:
                for a in announcers:
                    a.close()
                built.close()
            usage = resource.getrusage(resource.RUSAGE_SELF)
            summaries = [{"node": n, "event": "stopped", "counters": built.nodes[n].counters(),
                          "rate": _node_rate(built.nodes[n], stats), "cpu_s": round(usage.ru_utime + usage.ru_stime, 3),
                          "callback_errors": bus.callback_errors.total, **_extra_summary(n, built)} for n in names]
            if len(names) > 1:
                for s in summaries:
                    s["process"] = label  # cpu_s is the whole process's
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    for summary in summaries:
        log.info("node %s stopped: %s", summary["node"], summary)
        print(json.dumps(summary), flush=True)
    return 0


def _node_rate(node, stats) -> dict:
    """The loop's statistics as ``node`` saw them: the loop's own for a node stepped every
    cycle; for a slower node (stepped every n-th cycle) its own cycles and overruns."""
    loop = stats.as_dict()
    if abs(node.period_s * stats.rate_hz - 1.0) < 1e-9:
        return loop
    counters = node.counters()
    return {**loop, "rate_hz": 1.0 / node.period_s, "cycles": counters.get("cycles", 0),
            "overruns": counters.get("overruns", 0), "loop_rate_hz": stats.rate_hz}


def _extra_summary(name: str, built) -> dict:
    node = built.nodes[name]
    if name == "teleop":
        return {"status": node.status}
    out = {"driver": type(node.driver).__name__, "driver_state": node.driver.state.value,
           "rejected": dict(node.inbox.rejects.counts)}
    if built.port is not None:
        out["passivity"] = built.port.summary()
    if getattr(node, "channel_port", None) is not None:  # the hand side of the two-port
        out["two_port"] = node.channel_port.summary()
    return out
