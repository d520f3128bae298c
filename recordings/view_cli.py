"""``exograsp view``: the live Rerun view of a running session, a separate bus subscriber.

The Zenoh callbacks only queue ``(key, receive time, payload)``; the main thread decimates
each topic to the display rate (``View.wants``, default 30 Hz) before decoding, feeds the
``recordings.view.View`` and flushes it every ``flush_s``. Nothing is sent back, so the
control loop never waits for the view; a message that does not decode is counted and
skipped. SIGINT/SIGTERM (or ``--duration``) ends it: the signal only sets a flag that the
loop reads between messages (a KeyboardInterrupt raised inside Rerun's or Zenoh's native
calls could be lost, and the node then ran until the session killed it, its .rrd without a
footer); the last rows are flushed, the stream closed and one JSON line
``{"event": "stopped", ...}`` printed.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import signal
import threading
import time
import tomllib
from pathlib import Path
from urllib.parse import quote

from teleop.bus import codec
from teleop.bus import topics as T
from teleop.bus.transport import add_bus_arguments, bus_config_from_args
from recordings.view import DISPLAY_RATE_HZ, VIEW_TOPICS, View

log = logging.getLogger(__name__)

WEB_PORT = 9090


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "view", help="live Rerun view of the bus (hand, object, plots, episode markers)",
        description="Subscribe to a running session's bus and draw it in Rerun: the SVH model, object and "
        "wrist poses, per-finger commanded vs measured positions, contact currents, torques, passivity per "
        "port, loop rates and latency, status values and episode markers (decimated to --rate-hz).",
    )
    out = p.add_mutually_exclusive_group()
    out.add_argument("--save", type=Path, metavar="FILE.rrd", help="write the stream to an .rrd file")
    out.add_argument("--serve", action="store_true", help="serve Rerun's web viewer (and gRPC) for a remote screen")
    p.add_argument("--rate-hz", type=float, default=DISPLAY_RATE_HZ, help="display rate per topic (default 30)")
    p.add_argument("--urdf", type=Path, default=None, metavar="FILE.urdf", help="hand URDF (default: the SVH model)")
    p.add_argument("--metadata", type=Path, default=None, metavar="FILE.toml",
                   help="session metadata TOML (its [object] table draws the object's shape)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--web-port", type=int, default=WEB_PORT, help="port of the web viewer with --serve")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def _object_params(metadata: Path | None) -> dict:
    if metadata is None:
        return {}
    with open(metadata, "rb") as f:
        return dict(tomllib.load(f).get("object", {}))


def live_view(bus, view: View, *, duration_s: float | None = None, flush_s: float = 0.1, stop=None) -> dict:
    """Feed ``view`` from ``bus`` until SIGINT/SIGTERM, ``duration_s`` or ``stop()``; returns counters."""
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    for key in VIEW_TOPICS:
        bus.subscribe(key, lambda k, payload: inbox.put((str(k), time.time_ns(), payload)))
    print(json.dumps({"node": "view", "event": "ready"}), flush=True)  # the session starts the nodes after this
    rejects = codec.RejectCounter(log)
    received = fed = 0
    t_end = None if duration_s is None else time.monotonic() + duration_s
    next_flush = time.monotonic() + flush_s
    try:
        while (t_end is None or time.monotonic() < t_end) and not (stop and stop()):
            try:
                key, t_ns, payload = inbox.get(timeout=flush_s)
            except queue.Empty:
                key = None
            if key is not None:
                received += 1
                if view.wants(key, t_ns):
                    try:
                        msg = codec.decode(T.TOPICS[key].msg_type, payload)
                    except Exception as exc:  # a bad message never stops the view
                        rejects.reject("undecodable", f"{key}: {exc}")
                    else:
                        view.feed(key, t_ns, msg)
                        fed += 1
            if time.monotonic() >= next_flush:
                view.flush()
                next_flush = time.monotonic() + flush_s
    except KeyboardInterrupt:
        pass
    view.flush()
    return {"received": received, "drawn": fed, "rejected": rejects.total}


def run(args: argparse.Namespace) -> int:
    import rerun as rr

    from recordings.operator_view import OperatorHand
    from recordings.replay import check_display
    from sim_backend.svh_model import urdf_path
    from teleop.bus.transport import ZenohBus

    stopping = threading.Event()

    def _on_signal(signum, frame) -> None:
        stopping.set()

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    stream = rr.RecordingStream("exograsp_live")
    if args.save is not None:
        stream.save(args.save)
    elif args.serve:
        grpc_url = stream.serve_grpc()
        rr.serve_web_viewer(web_port=args.web_port, connect_to=grpc_url, open_browser=False)
        print(f"open http://127.0.0.1:{args.web_port}/?url={quote(grpc_url, safe='')} in a browser", flush=True)
    else:
        check_display()
        stream.spawn()
    view = View(stream, start_ns=time.time_ns(), urdf=Path(args.urdf or urdf_path()).read_bytes(),
                object_params=_object_params(args.metadata), rate_hz=args.rate_hz,
                operator=OperatorHand(stream, rate_hz=args.rate_hz))
    with ZenohBus(bus_config_from_args(args)) as bus:
        counters = live_view(bus, view, duration_s=args.duration, stop=stopping.is_set)
        print(json.dumps({"node": "view", "event": "stopping"}), flush=True)
    stream.flush()
    stream.disconnect()
    print(json.dumps({"node": "view", "event": "stopped", "entities": len(view.entities), **counters}), flush=True)
    return 0
