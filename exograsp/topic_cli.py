"""``exograsp topic list|echo|hz|pub``: the live bus, decoded, with the contract's units.

- ``list``: every topic of ``teleop.bus.topics`` (type, nominal rate, units); with
  ``--duration S`` also the messages heard on each in S seconds and their rate.
- ``echo TOPIC``: each message as one JSON line (JointState: name → value per field, with
  the field's unit; String: its JSON object), ``--count N`` then stop.
- ``hz TOPIC``: the receive rate over ``--duration`` (mean, min/max period).
- ``pub TOPIC JSON``: publish one message: for a JointState ``{"name": [...],
  "position": [...], ...}``, for a String topic the JSON object itself.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np

from teleop.bus import codec
from teleop.bus import topics as T
from teleop.bus.transport import add_bus_arguments, bus_config_from_args
from teleop.errors import TeleopError


def _handler(func):
    def run(args) -> int:
        try:
            return func(args)
        except TeleopError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1

    return run


def register(subparsers) -> None:
    p = subparsers.add_parser("topic", help="list, echo, measure and publish bus topics (decoded, with units)",
                              description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="topic_command", metavar="ACTION", required=True)
    q = sub.add_parser("list", help="the contract's topics; with --duration also what is heard")
    q.add_argument("--duration", type=float, default=0.0, metavar="S", help="listen S seconds and count messages")
    add_bus_arguments(q)
    q.set_defaults(func=_handler(_list))
    q = sub.add_parser("echo", help="print each message of TOPIC as one JSON line")
    q.add_argument("topic", help="key, e.g. exograsp/hand/commands (or without the exograsp/ prefix)")
    q.add_argument("--count", type=int, default=0, metavar="N", help="stop after N messages (default: Ctrl-C)")
    q.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    add_bus_arguments(q)
    q.set_defaults(func=_handler(_echo))
    q = sub.add_parser("hz", help="receive rate of TOPIC")
    q.add_argument("topic")
    q.add_argument("--duration", type=float, default=5.0, metavar="S", help="measure over S seconds (default 5)")
    add_bus_arguments(q)
    q.set_defaults(func=_handler(_hz))
    q = sub.add_parser("pub", help="publish one message on TOPIC")
    q.add_argument("topic")
    q.add_argument("message", help='JSON: JointState {"name": [...], "position": [...]}; String: the object')
    q.add_argument("--wait", type=float, default=1.0, metavar="S", help="wait S s for subscribers first (default 1)")
    add_bus_arguments(q)
    q.set_defaults(func=_handler(_pub))


def resolve(key: str) -> T.TopicSpec:
    """The spec of ``key`` (``exograsp/`` may be left out)."""
    return T.topic(key if key.startswith("exograsp/") else f"exograsp/{key}")


def as_dict(spec: T.TopicSpec, msg) -> dict:
    """A decoded message as plain JSON data with the contract's units."""
    if spec.msg_type == codec.JOINT_STATE:
        js = codec.joint_state_arrays(msg)
        out = {"stamp_s": js.stamp_s}
        for field in ("position", "velocity", "effort"):
            values = getattr(js, field)
            if len(values):
                out[f"{field} [{spec.units.get(field, '?')}]"] = dict(zip(js.names or map(str, range(len(values))),
                                                                           values.round(6).tolist()))
        return out
    if spec.msg_type == codec.POSE_STAMPED:
        pos, quat, stamp = codec.pose_arrays(msg)
        return {"stamp_s": stamp, "pos_m": pos.tolist(), "quat_wxyz": quat.tolist()}
    try:
        return json.loads(msg.data)
    except ValueError:
        return {"text": msg.data}


def _listen(args, keys, on_message, duration_s, done=None) -> None:
    from teleop.bus.transport import ZenohBus

    with ZenohBus(bus_config_from_args(args)) as bus:
        for key in keys:
            bus.subscribe(key, on_message)
        t_end = None if duration_s is None else time.monotonic() + duration_s
        try:
            while (t_end is None or time.monotonic() < t_end) and not (done and done.is_set()):
                time.sleep(0.02)
        except KeyboardInterrupt:
            pass


def _list(args) -> int:
    seen: dict[str, list[float]] = {}
    if args.duration > 0:
        _listen(args, list(T.TOPICS), lambda k, p: seen.setdefault(str(k), []).append(time.monotonic()), args.duration)
    print(f"{'topic':<32} {'type':<28} {'rate':>7}  {'heard':>7}  units")
    for key, spec in T.TOPICS.items():
        units = ", ".join(f"{f}: {u}" for f, u in spec.units.items() if u != "-") or "-"
        heard = f"{len(seen.get(key, [])) / args.duration:6.1f}/s" if args.duration > 0 else ""
        rate = f"{spec.rate_hz:g} Hz" if spec.rate_hz else "event"
        print(f"{key:<32} {spec.msg_type:<28} {rate:>7}  {heard:>7}  {units}")
    return 0


def _echo(args) -> int:
    spec, done, n = resolve(args.topic), threading.Event(), [0]

    def on_message(key, payload) -> None:
        if done.is_set():
            return
        try:
            print(json.dumps(as_dict(spec, codec.decode(spec.msg_type, payload))), flush=True)
        except Exception as exc:  # a bad message is reported, never fatal
            print(json.dumps({"error": f"undecodable {spec.msg_type}: {exc}"}), flush=True)
        n[0] += 1
        if args.count and n[0] >= args.count:
            done.set()

    _listen(args, [spec.key], on_message, args.duration, done)
    return 0


def _hz(args) -> int:
    spec, t = resolve(args.topic), []
    _listen(args, [spec.key], lambda k, p: t.append(time.monotonic()), args.duration)
    if len(t) < 2:
        print(f"{spec.key}: {len(t)} messages in {args.duration:g} s")
        return 1
    dt = np.diff(t)
    print(f"{spec.key}: {len(t)} messages, {1 / dt.mean():.1f} Hz (nominal {spec.rate_hz:g}), period min "
          f"{dt.min() * 1e3:.2f} ms, max {dt.max() * 1e3:.2f} ms, std {dt.std() * 1e3:.2f} ms")
    return 0


def _pub(args) -> int:
    from teleop.bus.transport import ZenohBus
    from teleop.errors import BusError

    spec = resolve(args.topic)
    try:
        data = json.loads(args.message)
    except ValueError as exc:
        raise BusError(f"message: expected JSON, got {args.message!r} ({exc})") from None
    if spec.msg_type == codec.JOINT_STATE:
        if not isinstance(data, dict):
            raise BusError(f"{spec.key}: expected a JSON object with name/position/velocity/effort, got {data!r}")
        msg = codec.joint_state(data.get("name", ()), data.get("position", ()), data.get("velocity", ()),
                                data.get("effort", ()), stamp_s=time.time())
    elif spec.msg_type == codec.STRING:
        msg = codec.string_msg(json.dumps(data))
    else:
        raise BusError(f"{spec.key}: publishing {spec.msg_type} is not supported (JointState and String are)")
    with ZenohBus(bus_config_from_args(args)) as bus:
        pub = bus.publisher(spec.key)
        time.sleep(args.wait)
        pub.put(codec.encode(spec.msg_type, msg))
        time.sleep(0.2)
    print(f"published one {spec.msg_type} on {spec.key}")
    return 0
