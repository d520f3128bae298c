"""``build_nodes``: the one place where a session's nodes, drivers and laws are made.

    built = build_nodes(spec, bus, clock)                  # lockstep: all three
    built = build_nodes(spec, bus, clock, only=("exo",))   # exograsp node exo --spec FILE

Both modes call it with the same ``SessionSpec``, so a setting reaches its law along the
same path in both: ``spec.teleop.force_reflection.gain`` → ``ForceReflection(config=)``
here. ``Built.configs()`` reads the effective configs back from the built objects (what
each real-time child reports when it is ready). ``Built.on_cycle(k)`` runs the parts that
follow the nodes' cycle: the simulated wrist's approach and the operator's events.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

from exograsp import sim_scenario
from exograsp.spec import NODE_NAMES, SessionSpec, SpecError, base_config, driver_class
from exograsp.paths import calibration_path
from exograsp.spec_io import driver_options_class, spec_to_dict
from hardware import uhex
from hardware.uhex_kinematics import UHexKinematics
from sim_backend.errors import SimError
from sim_backend.objects import make_object
from teleop.calibration import Calibration
from teleop.nodes import ExoNode, ExoNodeConfig, HandNode, HandNodeConfig
from teleop.nodes.node import Node, every_n_cycles
from teleop.nodes.channel_ports import ExoChannelPort, HandChannelPort, LinkEmulator, power_scale
from teleop.nodes.ports import PassivityPort
from exograsp.operator_calibration import load_calibration
from teleop.passivity import PassivityController
from teleop.passivity_twoport import MasterPort
from teleop.teleop_node import TeleopLaws, TeleopNode, TeleopNodeConfig

log = logging.getLogger(__name__)


@dataclass
class Built:
    """What ``build_nodes`` made: ``nodes`` by name (stepping order ``NODE_NAMES``), the
    exo's passivity ``port``, the per-cycle ``extras`` (wrist approach, operator events)."""

    nodes: dict[str, Node] = field(default_factory=dict)
    port: PassivityPort | None = None
    operator_events: sim_scenario.OperatorEvents | None = None
    extras: list = field(default_factory=list)

    @property
    def ordered(self) -> list[Node]:
        return [self.nodes[n] for n in NODE_NAMES if n in self.nodes]

    def on_cycle(self, k: int) -> None:
        for extra in self.extras:
            extra(k)

    def configs(self) -> dict[str, dict]:
        """Per node, the configs its objects really hold (JSON-ready): node, driver options,
        laws. Equal in lockstep and in the real-time children for one spec."""
        out: dict[str, dict] = {}
        for name, node in self.nodes.items():
            c = {"node": spec_to_dict(node.config)}
            if name in ("hand", "exo"):
                c["driver"] = type(node.driver).__name__
                c["options"] = spec_to_dict(getattr(node.driver, "config", None))
            if name == "exo" and self.port is not None:
                c["passivity"] = spec_to_dict(self.port.controller.config)
                c["passivity_publish_every"] = self.port.publish_every
                c["passivity_two_port"] = isinstance(self.port, ExoChannelPort)
            if name == "exo" and self.operator_events is not None:
                op = self.operator_events.operator
                c["operator"] = {"program": getattr(op.program, "name", None), "seed": getattr(op.program, "seed", None)}
            if name == "hand" and getattr(node.driver, "obj", None) is not None:
                c["object"] = {"name": node.driver.obj.name, **spec_to_dict(dict(node.driver.obj.params))}
            if name == "teleop":
                laws = node.laws
                c.update(mapping=spec_to_dict(laws.mapping.config), force_reflection=spec_to_dict(laws.reflection.config),
                         nullspace=spec_to_dict(laws.solver.config),
                         calibration={"q_min_rad": laws.mapping.calibration.q_min_rad.tolist(),
                                      "q_max_rad": laws.mapping.calibration.q_max_rad.tolist()})
            out[name] = c
        return out

    def close(self) -> None:
        for name in reversed(NODE_NAMES):
            if name in self.nodes:
                try:
                    self.nodes[name].close()
                except Exception as exc:  # closing must not hide the run's result
                    log.warning("closing %s: %s", name, exc)
        if self.operator_events is not None:
            self.operator_events.close()


@dataclass(frozen=True)
class SceneOverride:
    """What a session spec cannot name: ``obj`` a ``SimObject`` on the table (None: the
    spec's), ``offset_hand_m`` its grasp offset (None: the spec object's), ``operator`` a
    ``VirtualOperator`` (None: the spec's program)."""

    obj: object = None
    offset_hand_m: tuple | None = None
    operator: object = None


def build_nodes(spec: SessionSpec, bus, clock, only=NODE_NAMES, calibration: Calibration | None = None,
                scene=None) -> Built:
    """The nodes ``only`` of ``spec`` on ``bus`` and ``clock`` (see the module docstring).
    ``calibration``: the operator's ranges (default: read from the operator's file; the
    nominal ranges, with a warning, when there is none). ``scene``: a ``SceneOverride``
    (another object and operator than the spec can name, e.g. generated instances)."""
    unknown = [n for n in only if n not in NODE_NAMES]
    if unknown:
        raise SpecError(f"no node named {unknown[0]!r}; nodes: {', '.join(NODE_NAMES)}")
    built = Built()
    try:
        if "exo" in only:
            _build_exo(spec, bus, clock, built, scene)
        if "hand" in only:
            _build_hand(spec, bus, clock, built, scene)
        if "teleop" in only:
            built.nodes["teleop"] = _build_teleop(spec, bus, clock, calibration)
    except BaseException:
        built.close()
        raise
    return built


def _driver(kind: str, spec: SessionSpec, clock, **extra):
    """The driver of ``spec.hand``/``spec.exo``: its options as ``config=``, the clock."""
    s = getattr(spec, kind)
    cls = driver_class(kind, s.driver)
    kwargs = dict(extra)
    if driver_options_class(cls) is not None:
        kwargs["config"] = s.options
    kwargs["clock"] = clock
    try:
        return cls(**kwargs)
    except SpecError:
        raise
    except Exception as exc:  # the driver's own error (SimError, HardwareError, ...), reworded
        raise SpecError(f"{kind} driver {s.driver!r}: {type(exc).__name__}: {exc}") from exc


def _build_exo(spec: SessionSpec, bus, clock, built: Built, scene=None) -> None:
    e, p = spec.exo, spec.teleop.passivity
    extra = {}
    if e.driver == "sim":
        if e.options.program:
            raise SpecError("exo.options.program: the session's program is scenario.program; leave this empty")
        extra["operator"] = (scene.operator if scene is not None and scene.operator is not None
                             else sim_scenario.seeded_operator(spec.scenario.program, spec.session.seed))
    driver = _driver("exo", spec, clock, **extra)
    every = every_n_cycles(e.rate_hz, p.publish_hz, "teleop.passivity.publish_hz")
    if p.two_port:
        energy_every = every_n_cycles(e.rate_hz, e.publish_hz, "exo.publish_hz")  # with the state samples
        master = MasterPort(1.0 / e.rate_hz, uhex.N_ACTUATORS, p.law_config())
        built.port = ExoChannelPort(master, _power_scale(spec), bus, clock, every, energy_every)
    else:
        built.port = PassivityPort(PassivityController(1.0 / e.rate_hz, uhex.N_ACTUATORS, p.law_config()), bus, clock,
                                   every)
    built.nodes["exo"] = ExoNode(driver, bus, clock, base_config(e, ExoNodeConfig), port_controller=built.port,
                                 limits=e.limits)
    built.operator_events = sim_scenario.OperatorEvents.for_driver(driver, bus, clock)
    if built.operator_events is not None:
        built.extras.append(built.operator_events.poll)


def _build_hand(spec: SessionSpec, bus, clock, built: Built, scene=None) -> None:
    h = spec.hand
    if h.driver == "sim" and spec.scenario.object.name == "none":  # free air: the scene's wrist, no object
        driver = _driver("hand", spec, clock, obj=None)
    elif h.driver == "sim" and not spec.scenario.wrist_approach:
        try:
            obj = make_object(spec.scenario.object.name, **spec.scenario.object.params())
        except SimError as exc:
            raise SpecError(f"scenario.object: {exc}") from None
        driver = _driver("hand", spec, clock, obj=obj)
    elif h.driver == "sim":
        try:
            own = {} if scene is None else {"obj": scene.obj, "offset_hand_m": scene.offset_hand_m}
            approach = sim_scenario.WristApproach.for_object(spec.scenario.object, clock, spec.scenario.approach_s,
                                                             **own)
        except SimError as exc:  # e.g. a mesh file that cannot be read
            raise SpecError(f"scenario.object: {exc}") from None
        spec = replace(spec, hand=replace(h, options=approach.hand_config(h.options)))
        driver = _driver("hand", spec, clock, obj=approach.obj)
        approach.driver = driver
        built.extras.insert(0, approach)
    else:
        driver = _driver("hand", spec, clock)
    built.nodes["hand"] = HandNode(driver, bus, clock, base_config(h, HandNodeConfig), limits=h.limits,
                                   channel_port=_hand_channel_port(spec, bus, clock))


def _power_scale(spec: SessionSpec):
    t = spec.teleop
    try:
        return power_scale(t.force_reflection.gain, t.feedback_gain)
    except ValueError as exc:
        raise SpecError(f"teleop.passivity.two_port: {exc}") from None


def _hand_channel_port(spec: SessionSpec, bus, clock) -> HandChannelPort | None:
    """The hand side of the two-port (None without ``teleop.passivity.two_port``); its energy
    goes out through the session's injected feedback delay and loss."""
    t = spec.teleop
    if not t.passivity.two_port:
        return None
    link = LinkEmulator(t.feedback_delay_s, t.feedback_loss, t.feedback_loss_seed + 1)
    every = every_n_cycles(spec.hand.rate_hz, spec.hand.publish_hz, "hand.publish_hz")  # with the state samples
    return HandChannelPort.for_hand(_power_scale(spec), t.force_reflection, bus, clock, t.passivity.enabled, every,
                                    link)


def _build_teleop(spec: SessionSpec, bus, clock, calibration: Calibration | None) -> TeleopNode:
    t = spec.teleop
    if calibration is None:
        path = calibration_path(spec)
        if path.exists():
            calibration = load_calibration(path)[0]
        else:
            log.warning("no calibration of operator %r at %s: using nominal joint ranges", spec.operator.id, path)
            calibration = Calibration.nominal()
    laws = TeleopLaws.default(calibration, t.mapping, t.force_reflection, t.nullspace, feedback_gain=t.feedback_gain)
    return TeleopNode(bus, clock, base_config(t, TeleopNodeConfig), laws=laws, kinematics=UHexKinematics())

