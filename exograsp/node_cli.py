"""``exograsp node hand|exo``: run one device node in real time on the Zenoh bus.

    exograsp node hand --driver sim --object glass
    exograsp node exo --driver sim --program power_sphere --connect tcp/127.0.0.1:7447

SIGINT or SIGTERM stops the loop; the node then zeroes/holds its device, disconnects the
driver, closes the bus, prints its final counters as one JSON line and exits 0.

Extension points (public; other CLI modules use them instead of reaching into argparse)::

    group = node_cli.register(subparsers)          # idempotent: the one ``node`` group
    group.add_node_command("teleop", help, configure, run)   # a new ``node KIND``
    group.device("exo").parser.add_argument_group(...)       # options of hand/exo
    group.device("exo").add_hooks(setup)                     # setup(args) -> NodeHooks | None

``NodeHooks`` adjust how a device node is built and run: ``driver_kwargs`` (the driver
constructor's arguments), ``port_controller`` (``ExoNode``'s port controller factory),
``on_cycle`` (a per-cycle hook) and ``summary`` (extra keys of the final JSON line).
"""

from __future__ import annotations

import argparse
import json
import logging
import weakref
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("exograsp.node")

DEVICE_KINDS: dict[str, str] = {"hand": "Schunk SVH hand", "exo": "U-HEx exoskeleton"}


@dataclass(frozen=True)
class NodeHooks:
    """What one extension changes in one run of ``node hand|exo`` (every field optional).

    ``driver_kwargs(kwargs, clock) -> kwargs``: the driver constructor's arguments, after
    ``--option``/``--object``/``--program`` (see ``driver_kwargs``).
    ``port_controller(bus, clock, config) -> PortController``: ``ExoNode(port_controller=)``
    (exo only, at most one extension may give it).
    ``on_cycle(node, bus, clock) -> on_cycle(k) | None``: called once the node is built.
    ``summary(node) -> dict``: merged into the final ``"stopped"`` JSON line."""

    driver_kwargs: Callable | None = None
    port_controller: Callable | None = None
    on_cycle: Callable | None = None
    summary: Callable | None = None


class DeviceCommand:
    """``node hand`` or ``node exo``: its ``parser`` and the hook setups of extensions,
    each ``setup(args) -> NodeHooks | None`` called once per run with the parsed args."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.parser: argparse.ArgumentParser | None = None  # set by ``register``
        self._setups: list[Callable] = []

    def add_hooks(self, setup: Callable) -> None:
        self._setups.append(setup)

    def hooks(self, args) -> list[NodeHooks]:
        return [h for h in (setup(args) for setup in self._setups) if h is not None]

    def run(self, args) -> int:
        return run_node(args, self)


class NodeGroup:
    """The ``node`` command: ``subparsers`` of its kinds, the device kinds' hooks."""

    def __init__(self, subparsers) -> None:
        self.subparsers = subparsers
        self.devices: dict[str, DeviceCommand] = {}

    def add_node_command(self, name: str, help: str, configure: Callable, run: Callable,
                         description: str | None = None) -> argparse.ArgumentParser:
        """``node NAME``: ``configure(parser)`` adds its options, then ``--duration`` and
        the bus options are added; ``run(args) -> exit code`` (typically via ``serve``)."""
        parser = self.subparsers.add_parser(name, help=help, description=description or help)
        configure(parser)
        parser.add_argument("--duration", type=float, default=None, metavar="S",
                            help="stop after S seconds (default: run until SIGINT/SIGTERM)")
        from teleop.bus import add_bus_arguments

        add_bus_arguments(parser)
        parser.set_defaults(func=run)
        return parser

    def device(self, kind: str) -> DeviceCommand:
        if kind not in self.devices:
            raise KeyError(f"no device node {kind!r}; device nodes: {', '.join(self.devices)}")
        return self.devices[kind]


#: The ``node`` group of each root ``subparsers`` (so that ``register`` is idempotent).
_GROUPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def register(subparsers) -> NodeGroup:
    """Add ``node`` with its ``hand`` and ``exo`` kinds to the root ``subparsers`` (once)
    and return its ``NodeGroup``; later calls return the same group."""
    if subparsers in _GROUPS:
        return _GROUPS[subparsers]
    usage = __doc__.split("\nExtension points")[0]  # the developer notes are not for --help
    p = subparsers.add_parser("node", help="run a device node (hand or exoskeleton) on the bus",
                              description=usage, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = _GROUPS[subparsers] = NodeGroup(p.add_subparsers(dest="node_kind", metavar="KIND", required=True))
    for kind, what in DEVICE_KINDS.items():
        device = group.devices[kind] = DeviceCommand(kind)
        device.parser = group.add_node_command(
            kind, f"the {what} node", lambda sp, k=kind: _device_options(sp, k), device.run,
            description=f"Run the {what} node: publish its states, apply its commands "
                        "(see docs/bus.md for the topics).")
    return group


def _device_options(sp: argparse.ArgumentParser, kind: str) -> None:
    from hardware.registry import exo_driver_names, hand_driver_names

    names = hand_driver_names() if kind == "hand" else exo_driver_names()
    sp.add_argument("--driver", required=True, metavar="NAME", help=f"driver name; valid: {', '.join(names)}")
    if kind == "hand":
        sp.add_argument("--object", metavar="NAME", default=None,
                        help="simulated object: sphere, glass or a mesh path (sim driver only)")
    else:
        sp.add_argument("--program", metavar="NAME", default=None, help="virtual operator program (sim driver only)")
    sp.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="extra driver constructor argument, e.g. port=/dev/ttyUSB0 (repeatable; "
                         "VALUE is read as JSON when it parses, else as text)")
    sp.add_argument("--config", metavar="TOML", default=None,
                    help=f"TOML file with a [{kind}_node] table (rate_hz, publish_hz, command_timeout_s)")
    sp.add_argument("--rate-hz", type=float, default=None, help="driver cycle [Hz] (default 1000)")
    sp.add_argument("--publish-hz", type=float, default=None, help="state topics [Hz] (default 200)")


def low_level_gil_switch(interval_s: float = 2e-4) -> None:
    """Make the interpreter hand the GIL over every ``interval_s`` (default 0.2 ms): the bus
    callback threads then delay a 1 kHz loop by at most that much, not by a whole period."""
    import sys

    sys.setswitchinterval(interval_s)


def _config_class(cls):
    """The dataclass type of the driver constructor's ``config`` parameter, if it has one."""
    import dataclasses
    import typing

    try:
        hint = typing.get_type_hints(cls.__init__).get("config")
    except (NameError, TypeError, AttributeError):  # unresolvable annotations: no config class
        return None
    for candidate in (hint, *typing.get_args(hint)):
        if isinstance(candidate, type) and dataclasses.is_dataclass(candidate):
            return candidate
    return None


def driver_kwargs(args, cls, clock) -> dict:
    """Constructor arguments for the driver class from ``--object`` (``obj``), ``--program``
    and ``--option KEY=VALUE``: each goes to the constructor when it has that parameter,
    else into its ``config`` dataclass when that has such a field (``SimExoConfig.seed``);
    ``clock`` is passed when the constructor takes one."""
    import dataclasses
    import inspect

    from teleop.errors import TeleopError

    params = inspect.signature(cls).parameters
    options: dict = {}
    for item in args.option:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise TeleopError(f"--option expects KEY=VALUE, got {item!r}")
        try:
            options[key] = json.loads(raw)
        except json.JSONDecodeError:
            options[key] = raw
    if getattr(args, "object", None) is not None:
        options["obj"] = args.object
    if getattr(args, "program", None) is not None:
        options["program"] = args.program
    config_cls = _config_class(cls) if "config" in params else None
    config_fields = {f.name for f in dataclasses.fields(config_cls)} if config_cls else set()
    kwargs = {k: v for k, v in options.items() if k in params}
    config_kwargs = {k: v for k, v in options.items() if k not in params and k in config_fields}
    unknown = [k for k in options if k not in kwargs and k not in config_kwargs]
    if unknown:
        flags = {"obj": "--object", "program": "--program"}
        valid = list(dict.fromkeys([n for n in params if n not in ("self", "clock", "config")] + sorted(config_fields)))
        raise TeleopError(
            f"driver {args.driver!r} ({cls.__name__}) does not take {', '.join(flags.get(k, k) for k in unknown)}; "
            f"it takes: {', '.join(valid) or 'nothing'}"
        )
    if config_kwargs:
        try:
            kwargs["config"] = config_cls(**config_kwargs)
        except (TypeError, ValueError) as exc:
            raise TeleopError(f"driver {args.driver!r}: bad {config_cls.__name__} options {config_kwargs}: {exc}") from exc
    if "clock" in params:
        kwargs["clock"] = clock
    return kwargs


def node_config(args):
    from dataclasses import replace

    from teleop.nodes import ExoNodeConfig, HandNodeConfig

    cls = HandNodeConfig if args.node_kind == "hand" else ExoNodeConfig
    config = cls.from_toml(args.config) if args.config else cls()
    overrides = {k: v for k, v in (("rate_hz", args.rate_hz), ("publish_hz", args.publish_hz)) if v is not None}
    return replace(config, **overrides)


def run_node(args, device: DeviceCommand | None = None) -> int:
    """``exograsp node hand|exo``: the device node of ``args.node_kind`` with ``args.driver``,
    built with the ``NodeHooks`` of ``device``'s extensions (if given)."""
    from hardware.registry import exo_driver_class, hand_driver_class

    from teleop.errors import TeleopError
    from teleop.nodes import ExoNode, HandNode

    kind = args.node_kind
    try:
        hooks = device.hooks(args) if device is not None else []
    except (TeleopError, ValueError) as exc:
        return _fail(kind, exc)
    ports = [h.port_controller for h in hooks if h.port_controller is not None]
    if len(ports) > 1 or (ports and kind != "exo"):
        return _fail(kind, TeleopError(f"{len(ports)} port controllers for node {kind}; at most one, exo only"))
    low_level_gil_switch()

    def make_node(bus, clock):
        config = node_config(args)
        cls = (hand_driver_class if kind == "hand" else exo_driver_class)(args.driver)
        kwargs = driver_kwargs(args, cls, clock)
        for h in hooks:
            if h.driver_kwargs is not None:
                kwargs = h.driver_kwargs(kwargs, clock)
        try:
            driver = cls(**kwargs)
        except Exception as exc:  # the driver's own error (SimError, HardwareError, ...), reworded
            raise TeleopError(f"{kind} driver {args.driver!r}: {type(exc).__name__}: {exc}") from exc
        log.info("node %s: driver %s, %s, %s", kind, args.driver, config, bus.config)
        try:
            extra = {"port_controller": ports[0](bus, clock, config)} if ports else {}
            node = (HandNode if kind == "hand" else ExoNode)(driver, bus, clock, config, **extra)
        except BaseException:
            driver.disconnect()
            raise

        def summary() -> dict:
            out = {"driver": args.driver, "driver_state": node.driver.state.value,
                   "rejected": dict(node.inbox.rejects.counts)}
            for h in hooks:
                out.update(h.summary(node) if h.summary is not None else {})
            return out

        node.summary = summary
        return node

    def on_cycle_factory(node, bus, clock):
        calls = [c for c in (h.on_cycle(node, bus, clock) for h in hooks if h.on_cycle is not None) if c is not None]
        if not calls:
            return None
        return calls[0] if len(calls) == 1 else (lambda k: [c(k) for c in calls])

    return serve(kind, make_node, args, on_cycle_factory)


def _fail(kind: str, exc: BaseException) -> int:
    import sys

    print(f"exograsp node {kind}: error: {exc}", file=sys.stderr)
    return 2


def serve(kind: str, make_node, args, on_cycle_factory=None) -> int:
    """Run one node in real time on a ``ZenohBus`` from ``args`` (``--connect/--listen``,
    ``--duration``) until SIGINT/SIGTERM or the duration; exit code 0, or 2 with a one-line
    error for bad options, a bad driver or a bus that cannot open.

    ``make_node(bus, clock) -> Node``; ``on_cycle_factory(node, bus, clock)`` may return an
    ``on_cycle(k)`` hook. Prints ``{"node", "event": "ready"}`` once running and, after
    ``node.close()``, ``{"node", "event": "stopped", "counters", "rate", "callback_errors",
    ...node.summary()}`` as JSON lines on stdout."""
    from hardware.errors import HardwareError

    from teleop.errors import TeleopError

    try:
        return _serve(kind, make_node, args, on_cycle_factory)
    except (TeleopError, HardwareError, ValueError, ImportError) as exc:
        return _fail(kind, exc)


def _serve(kind: str, make_node, args, on_cycle_factory) -> int:
    import signal
    import threading

    from hardware.clock import WallClock

    from teleop.bus import ZenohBus, bus_config_from_args
    from teleop.runner import run_realtime

    clock = WallClock()
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        log.info("node %s: %s received, stopping", kind, signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with ZenohBus(bus_config_from_args(args)) as bus:
            node = make_node(bus, clock)
            try:
                on_cycle = on_cycle_factory(node, bus, clock) if on_cycle_factory else None
                print(json.dumps({"node": kind, "event": "ready"}), flush=True)
                stats = run_realtime([node], stop, duration_s=args.duration, clock=clock, on_cycle=on_cycle)
            finally:
                node.close()
            summary = {"node": kind, "event": "stopped", "counters": node.counters(), "rate": stats.as_dict(),
                       "callback_errors": bus.callback_errors.total}
            extra = getattr(node, "summary", None)
            if callable(extra):
                summary.update(extra())
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    log.info("node %s stopped: %s", kind, summary)
    print(json.dumps(summary), flush=True)
    return 0

