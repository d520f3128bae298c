"""``SessionSpec``: one nested, typed description of a whole session.

Every setting of a session lives in one tree of frozen dataclasses, read from one nested
TOML file (``exograsp.spec_io.load_spec``), changed with ``--set dotted.key=VALUE``,
printed by ``exograsp spec show``, stored whole in each recording, and turned into nodes,
drivers and laws by one builder (``exograsp.build.build_nodes``)::

    [session]            duration_s, seed
    [bus]                teleop.bus.BusConfig            (connect, listen, mode, ...)
    [recorder]           RecorderSpec                    (enabled, attach_urdf)
    [operator]           OperatorSpec                    (id, calibration_dir)
    [scenario]           ScenarioSpec                    (program, approach_s)
    [scenario.object]    ObjectSpec                      (name, radius_m, height_m, ...)
    [hand]               HandSpec = HandNodeConfig + driver
    [hand.options]       the hand driver's own config    (SimHandConfig for "sim")
    [hand.limits]        teleop.safety.HandLimits        (position, velocity, current, torque)
    [exo]                ExoSpec = ExoNodeConfig + driver
    [exo.options]        the exo driver's own config     (SimExoConfig for "sim")
    [exo.limits]         teleop.safety.ExoLimits         (torque, velocity, position)
    [teleop]             TeleopSpec = TeleopNodeConfig + the laws' configs:
    [teleop.calibration] CalibrationConfig   [teleop.mapping]  MappingConfig
    [teleop.mapping.filter] FilterConfig     [teleop.force_reflection] ForceReflectionConfig
    [teleop.nullspace]   NullSpaceConfig     [teleop.passivity] PassivitySpec = PassivityConfig + publish_hz
    [process]            ProcessSpec         (scheduling of the real-time processes)

How a new component adds its settings:

- **a driver** (e.g. ``hand.driver = "svh-serial"``): give its constructor a
  ``config: SvhSerialConfig | None = None`` parameter (a frozen dataclass with documented
  defaults: ``port: str = "/dev/ttyUSB0"``, ...) and register the driver by name in
  ``hardware.registry``. Its fields are then ``[hand.options]`` (``--set
  hand.options.port='"/dev/ttyACM0"'``), typed and checked like every other key, and the
  builder passes them as ``config=``; nothing here changes. A U-HEx CAN driver does the
  same with ``interface``, ``channel``, ``bitrate`` under ``[exo.options]``.
- **a law or a node setting** (e.g. safety limits): a frozen dataclass in its own module
  (``teleop/safety.py: SafetyConfig``), one field here with a ``default_factory``
  (``safety: SafetyConfig = field(default_factory=SafetyConfig)`` in ``TeleopSpec``), and
  one line in ``exograsp.build`` passing it to the law. A bus setting (``bus.secure``) is a
  field of ``teleop.bus.BusConfig``.

Field types drive the loader: ``float``, ``int``, ``bool``, ``str``, tuples of them,
``X | None`` (TOML ``"none"``) and nested dataclasses (TOML tables). Floats must be finite,
``*_hz`` and ``*timeout_s`` > 0, other ``*_s`` >= 0; the dataclass's own ``__post_init__``
checks the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

from hardware.driver import Driver
from hardware.registry import exo_driver_class, hand_driver_class
from sim_backend.errors import SimError
from sim_backend.mesh_files import check_file
from sim_backend.objects import MESH_SUFFIXES, OBJECT_NAMES
from sim_backend.postures.loader import load_program
from teleop.bus import BusConfig
from teleop.calibration import CalibrationConfig
from teleop.errors import TeleopConfigError
from teleop.force_reflection import ForceReflectionConfig
from teleop.mapping import MappingConfig
from teleop.nodes import ExoNodeConfig, HandNodeConfig
from teleop.nullspace import NullSpaceConfig
from teleop.passivity import PassivityConfig
from teleop.safety import ExoLimits, HandLimits
from teleop.rate import whole_multiple
from teleop.teleop_node import TeleopNodeConfig

#: The node names ``build_nodes(only=...)`` and ``exograsp node NAME`` know, in stepping order.
NODE_NAMES = ("exo", "hand", "teleop")


class SpecError(TeleopConfigError):
    """A session spec (file, table, key or value) that cannot be used; names the key."""


@dataclass(frozen=True)
class RunSpec:
    """``[session]``: ``duration_s`` teleoperation time after calibration (20 s); ``seed``
    of the virtual operator (0: its program's own; else added to it)."""

    duration_s: float = 20.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise SpecError(f"session.duration_s: expected > 0 s, got {self.duration_s!r}")


@dataclass(frozen=True)
class RecorderSpec:
    """``[recorder]``: ``enabled`` write ``OUT/<id>.mcap`` (True); ``attach_urdf`` attach
    the SVH model for the replay (True)."""

    enabled: bool = True
    attach_urdf: bool = True


@dataclass(frozen=True)
class OperatorSpec:
    """``[operator]``: ``id`` names the calibration ``<calibration_dir>/<id>.toml``
    ("virtual"; ``exograsp session`` sets the dir to ``OUT/calibration``)."""

    id: str = "virtual"
    calibration_dir: str = "calibration"


@dataclass(frozen=True)
class ObjectSpec:
    """``[scenario.object]``: the object on the table (simulated hand only).

    ``name``: ``sphere``, ``glass``, ``cylinder``, the path of a mesh file (.obj/.stl/.ply)
    or ``none`` (free air). Sphere: ``radius_m`` (0.035). Glass: ``height_m`` (0.12),
    ``top_diameter_m`` (0.075), ``bottom_diameter_m`` (0.06), ``wall_m`` (0.004). Cylinder:
    ``radius_m``, ``height_m``, ``lying`` (False: standing). Mesh: ``mesh_scale`` (1.0),
    ``mesh_collision`` ("hull" or "decompose"). All: ``mass_kg`` (0: the kind's default,
    0.1 kg, glass 0.15 kg), ``friction`` (1.0), ``stand_m`` (0: on the table; else the
    height of the stand it sits on, ``sim_backend.objects.on_stand``), ``offset_m`` (the
    hand-frame offset [m] of the grasp pose; empty: the object's default)."""

    name: str = "glass"
    radius_m: float = 0.035
    height_m: float = 0.12
    top_diameter_m: float = 0.075
    bottom_diameter_m: float = 0.06
    wall_m: float = 0.004
    mesh_scale: float = 1.0
    mesh_collision: str = "hull"
    mass_kg: float = 0.0
    friction: float = 1.0
    lying: bool = False
    stand_m: float = 0.0
    offset_m: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if len(self.offset_m) not in (0, 3) or self.stand_m < 0:
            raise SpecError(f"scenario.object: offset_m must be empty or 3 numbers [m] and stand_m >= 0, "
                            f"got {self.offset_m!r}, {self.stand_m!r}")
        if self.name != "none" and self.name not in OBJECT_NAMES and Path(self.name).suffix.lower() not in MESH_SUFFIXES:
            raise SpecError(f"scenario.object.name: unknown object {self.name!r}; valid: none, {', '.join(OBJECT_NAMES)} "
                            f"or the path of a mesh file ({'/'.join(MESH_SUFFIXES)})")
        if self.kind == "mesh":  # a missing or truncated mesh is found here, before any node starts
            try:
                check_file(self.name)
            except SimError as exc:
                raise SpecError(f"scenario.object.name: {exc}") from None

    @property
    def kind(self) -> str:
        return self.name if self.name in ("sphere", "glass", "cylinder", "none") else "mesh"

    def params(self) -> dict:
        """``sim_backend.objects.make_object(name, **params())`` of this kind."""
        own = {"sphere": {"radius_m": self.radius_m},
               "glass": {"height_m": self.height_m, "top_diameter_m": self.top_diameter_m,
                         "bottom_diameter_m": self.bottom_diameter_m, "wall_m": self.wall_m},
               "cylinder": {"radius_m": self.radius_m, "height_m": self.height_m, "lying": self.lying},
               "none": {},
               "mesh": {"scale": self.mesh_scale, "collision": self.mesh_collision}}[self.kind]
        return {**own, **({"mass_kg": self.mass_kg} if self.mass_kg > 0 else {}), "friction": self.friction}


@dataclass(frozen=True)
class ScenarioSpec:
    """``[scenario]``: ``program`` of the virtual operator ("": the object's, filled in by
    the loader for a sim exo); ``wrist_approach``: the simulated wrist starts above the
    object and descends onto its grasp pose in ``approach_s`` (0.5 s) from the hand node's
    first cycle (True; False: the wrist stays at ``hand.options.scene.wrist_pos_m``);
    ``object``: ``ObjectSpec``."""

    program: str = ""
    wrist_approach: bool = True
    approach_s: float = 0.5
    object: ObjectSpec = field(default_factory=ObjectSpec)

    def __post_init__(self) -> None:
        if self.program:
            try:
                load_program(self.program)  # unknown names and bad steps, before any node starts
            except SimError as exc:
                raise SpecError(f"scenario.program: {exc}") from None


@dataclass(frozen=True)
class HandSpec(HandNodeConfig):
    """``[hand]``: the hand node (``HandNodeConfig``: rate_hz, publish_hz, command_timeout_s,
    publish_poses), ``driver`` by registry name ("sim"), ``options``: the driver's config
    dataclass (its constructor's ``config`` parameter; None when it has none), ``limits``:
    ``teleop.safety.HandLimits`` (position, velocity, current, torque; enforced by the node)."""

    driver: str = "sim"
    options: object = None
    limits: HandLimits = field(default_factory=HandLimits)

    def __post_init__(self) -> None:
        _divides(self.publish_hz, self.rate_hz, "hand.publish_hz", "hand.rate_hz")


@dataclass(frozen=True)
class ExoSpec(ExoNodeConfig):
    """``[exo]``: the exo node (``ExoNodeConfig``: rate_hz, publish_hz, command_timeout_s),
    ``driver`` ("sim") and its ``options`` (as ``HandSpec``), ``limits``:
    ``teleop.safety.ExoLimits`` (torque, velocity, position; enforced by the node)."""

    driver: str = "sim"
    options: object = None
    limits: ExoLimits = field(default_factory=ExoLimits)

    def __post_init__(self) -> None:
        _divides(self.publish_hz, self.rate_hz, "exo.publish_hz", "exo.rate_hz")


@dataclass(frozen=True)
class PassivitySpec(PassivityConfig):
    """``[teleop.passivity]``: ``PassivityConfig`` of the controller at the exo's actuator
    ports, plus ``publish_hz`` of PASSIVITY (100 Hz). For a sim exo the loader fills the
    optional model ``port_mass_nm_s_rad`` with ``sim_scenario.sim_damping_caps`` unless given
    (it can only make the controller more cautious). ``two_port``: the exo <-> hand channel's
    two-port controller instead (``teleop.nodes.channel_ports``: each side's budget is the
    other's energy, exchanged on ``exograsp/teleop/energy/*``; False, the one-port)."""

    publish_hz: float = 100.0
    two_port: bool = False

    def law_config(self) -> PassivityConfig:
        return base_config(self, PassivityConfig)


@dataclass(frozen=True)
class TeleopSpec(TeleopNodeConfig):
    """``[teleop]``: the teleop node (``TeleopNodeConfig``: rate_hz, feedback, feedback_gain,
    watchdog timeouts, ...) and every law's config. ``mapping``'s thumb fit is the operator's
    (from the calibration file) unless ``thumb_coefficients``/``thumb_offset`` are given."""

    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    force_reflection: ForceReflectionConfig = field(default_factory=ForceReflectionConfig)
    nullspace: NullSpaceConfig = field(default_factory=NullSpaceConfig)
    passivity: PassivitySpec = field(default_factory=PassivitySpec)


#: Where the teleop node may run (``ProcessSpec.teleop_in``).
TELEOP_HOSTS = ("auto", "exo", "own")


@dataclass(frozen=True)
class ProcessSpec:
    """``[process]``: how a real-time session runs its processes. ``low_level_nice`` of the
    1 kHz exo and hand processes (-10; needs the right to raise priority, else a warning);
    ``low_level_cpus`` they are pinned to, one each ((0, 1); () = none);
    ``low_level_fifo_priority`` their SCHED_FIFO priority (50; 0 = normal);
    ``teleop_in``: where the teleop node runs: "exo" (in the exo node's process, stepped
    right after the exo in its loop, so the operator's joints reach the law and its torques
    the exo without a bus hop; its topics are still published), "own" (a process of its
    own, SCHED_FIFO ``teleop_fifo_priority``, 40) or "auto" (default: "exo" when the teleop
    node runs at the exo's rate, e.g. both at 1 kHz, else "own": a slower law's cycle would
    lengthen every n-th exo cycle); ``recorder_nice`` (-10: the recorder keeps up with the
    1 kHz topics when other work loads the machine; not real time, whose budget the loops need);
    ``ready_timeout_s``: how long a child or the recorder may take to report ready (60 s);
    ``max_restarts``: how many times a node process that dies mid-session is restarted (3;
    0 = never; see ``exograsp.supervisor``)."""

    low_level_nice: int = -10
    low_level_cpus: tuple[int, ...] = (0, 1)
    low_level_fifo_priority: int = 50
    teleop_fifo_priority: int = 40
    teleop_in: str = "auto"
    recorder_nice: int = -10
    ready_timeout_s: float = 60.0
    max_restarts: int = 3

    def __post_init__(self) -> None:
        if not (isinstance(self.max_restarts, int) and self.max_restarts >= 0):
            raise SpecError(f"process.max_restarts must be an integer >= 0, got {self.max_restarts!r}")
        if self.teleop_in not in TELEOP_HOSTS:
            raise SpecError(f"process.teleop_in: expected one of {', '.join(TELEOP_HOSTS)}, got {self.teleop_in!r}")


@dataclass(frozen=True)
class SessionSpec:
    """The whole session (see the module docstring for the tables)."""

    session: RunSpec = field(default_factory=RunSpec)
    bus: BusConfig = field(default_factory=BusConfig)
    recorder: RecorderSpec = field(default_factory=RecorderSpec)
    operator: OperatorSpec = field(default_factory=OperatorSpec)
    scenario: ScenarioSpec = field(default_factory=ScenarioSpec)
    hand: HandSpec = field(default_factory=HandSpec)
    exo: ExoSpec = field(default_factory=ExoSpec)
    teleop: TeleopSpec = field(default_factory=TeleopSpec)
    process: ProcessSpec = field(default_factory=ProcessSpec)

    def __post_init__(self) -> None:
        """Rates that must fit together (else the nodes could not be built or stepped)."""
        _divides(self.teleop.passivity.publish_hz, self.exo.rate_hz, "teleop.passivity.publish_hz", "exo.rate_hz")
        base_hz = max(self.exo.rate_hz, self.hand.rate_hz)
        for key, rate_hz in (("exo.rate_hz", self.exo.rate_hz), ("hand.rate_hz", self.hand.rate_hz),
                             ("teleop.rate_hz", self.teleop.rate_hz)):
            _divides(rate_hz, base_hz, key, "the fastest node's rate (lockstep steps every node on its cycle)")


def _divides(slow_hz: float, fast_hz: float, key: str, what: str) -> None:
    if whole_multiple(fast_hz, slow_hz) is None:
        raise SpecError(f"{key}: {slow_hz:g} Hz must divide {what} = {fast_hz:g} Hz (e.g. 1000, 200, 100)")


def base_config(spec, cls):
    """The ``cls`` instance carrying ``spec``'s values of ``cls``'s fields (``HandSpec`` →
    ``HandNodeConfig``): what a node or law is given, without the spec's extra fields."""
    return cls(**{f.name: getattr(spec, f.name) for f in fields(cls) if f.init})


def driver_class(kind: str, name: str) -> type[Driver]:
    """The registered ``hand`` or ``exo`` driver class called ``name``."""
    return (hand_driver_class if kind == "hand" else exo_driver_class)(name)
