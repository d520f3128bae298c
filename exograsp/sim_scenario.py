"""How a simulated session is set up (app layer): the simulation's parts the builder
(``exograsp.build``) uses when a device is the simulation's.

- the wrist of the sim hand approaches the object (``WristApproach``; the operator's arm,
  which the U-HEx does not sense), with a per-object grasp offset;
- the virtual operator runs the program for the object (``PROGRAM_FOR_OBJECT``), its
  posture variations drawn with the program's seed + the session seed (``seeded_operator``);
- when the operator has no stored calibration it performs the calibration routine in
  lockstep, worn in a sim exo (``virtual_calibration``, ``CalibrationScript``);
- the passivity damping is capped per port from the operator's inertias (``sim_damping_caps``);
- the operator's events reach EVENTS and it starts on the session's word (``OperatorEvents``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from exograsp.operator_calibration import CalibrationCollector
from exograsp.spec import base_config
from hardware import uhex
from hardware.clock import Clock, SimClock
from hardware.uhex_kinematics import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD, UHexKinematics
from sim_backend import cli as sim_cli
from sim_backend.objects import make_object, on_stand
from sim_backend.postures.loader import load_program
from sim_backend.scene import SceneConfig, palm_down_quat_wxyz
from sim_backend.sim_exo import SimExo
from sim_backend.sim_hand import SimHandConfig
from sim_backend.virtual_operator import OperatorConfig, VirtualOperator
from teleop.bus import LocalBus, codec, topics
from teleop.calibration import CalibrationRecorder, GuidedCalibration
from teleop.nodes import ExoNode, ExoNodeConfig
from teleop.passivity import damping_cap_nm_s_rad
from teleop.runner import run_lockstep

#: Where the simulated wrist puts each object relative to ``exograsp sim smoke``'s grasp
#: pose, in the hand frame [m] (x across the fingers, z along them): the sphere sits 1 cm
#: towards the index and 2 cm further out, so that index and middle wrap it too.
GRASP_OFFSET_FOR_OBJECT = {"sphere": (-0.01, 0.0, 0.02)}

#: The virtual operator's program for each object (``sim_backend/postures/programs``).
PROGRAM_FOR_OBJECT = {"sphere": "power_sphere", "glass": "glass_wrap"}


def seeded_operator(program: str, seed: int) -> VirtualOperator:
    """The ``VirtualOperator`` running ``program`` whose posture variations are drawn with
    the program's seed + ``seed`` (``seed`` 0: the program as written)."""
    prog = load_program(program)
    return VirtualOperator(replace(prog, seed=prog.seed + int(seed)))


def sim_exo(program: str, seed: int, clock) -> SimExo:
    """The SimExo worn by ``seeded_operator(program, seed)``."""
    return SimExo(operator=seeded_operator(program, seed), clock=clock)


# --------------------------------------------------------------------------- the operator's link
class OperatorEvents:
    """The virtual operator's link to the session: forwards its session events
    (``pop_events()``) to EVENTS, with ``stamp_s`` on the node's clock and ``source:
    "operator"``; holds its program (``operator.wait()``) until the session sends
    ``{"start_operator": true}`` on CONTROL, then starts it and answers
    ``{"node": "operator", "event": "started"}`` on READY. Call ``poll()`` every cycle
    (the start is applied there, in the node's thread)."""

    def __init__(self, operator, bus, clock: Clock) -> None:
        self.operator, self.clock = operator, clock
        self._pub = bus.publisher(topics.EVENTS)
        self._ready_pub = bus.publisher(topics.READY)
        self.published: list[dict] = []
        self._start_requests = 0
        self._answered = 0
        operator.wait()
        self._sub = bus.subscribe(topics.CONTROL, self._on_control)

    @classmethod
    def for_driver(cls, driver, bus, clock: Clock) -> "OperatorEvents | None":
        operator = getattr(driver, "operator", None)
        if operator is None or not hasattr(operator, "pop_events"):
            return None
        return cls(operator, bus, clock)

    def _on_control(self, key: str, payload: bytes) -> None:
        msg = codec.json_from_payload(payload)
        if isinstance(msg, dict) and msg.get("start_operator"):
            self._start_requests += 1

    def poll(self, k: int = 0) -> None:
        if self._start_requests > self._answered:  # each request is answered (one may be lost)
            self._answered = self._start_requests
            if self.operator.waiting:
                self.operator.start()
            self._ready_pub.put(codec.json_payload({"node": "operator", "event": "started",
                                                    "stamp_s": round(self.clock.now_s(), 6)}))
        for event in self.operator.pop_events():
            event = {"stamp_s": round(self.clock.now_s(), 6), "source": "operator", **event}
            self.published.append(event)
            self._pub.put(codec.json_payload(event, default=float))

    def close(self) -> None:
        self._sub.close()


# --------------------------------------------------------------------------- simulated wrist
class WristApproach:
    """Places the simulated SVH for a grasp: the wrist starts ``clearance_m`` above the
    grasp pose of the object (palm down, fingers open around it) and descends to it during
    ``[start_s, start_s + duration_s]`` (the operator's arm, which the U-HEx does not sense).

    The grasp pose is the one of ``exograsp sim smoke`` (``sim_backend.cli`` constants):
    the object's centre under the proximal phalanges, pressed lightly into the palm."""

    def __init__(self, obj, clock, start_s: float | None = None, duration_s: float = 0.5, clearance_m: float = 0.08,
                 offset_hand_m=(0.0, 0.0, 0.0)) -> None:
        self.obj = obj
        self.grasp_pos_m = sim_cli.grasp_wrist_pos_m(obj, SceneConfig().table_top_z_m, offset_hand_m)
        self.above_pos_m = self.grasp_pos_m + np.array([0.0, 0.0, clearance_m])
        self.quat_wxyz = np.array(palm_down_quat_wxyz())
        self.clock, self.start_s, self.duration_s = clock, start_s, duration_s
        self.driver = None
        self.done = False

    @classmethod
    def for_object(cls, spec, clock, duration_s: float, start_s: float | None = None, obj=None,
                   offset_hand_m=None) -> "WristApproach":
        """The approach onto the object of ``spec`` (an ``ObjectSpec``, on its stand) with its
        grasp offset (``spec.offset_m``, else the object's default); ``obj`` (a ``SimObject``,
        e.g. a generated instance) replaces the spec's object and ``offset_hand_m`` its offset."""
        if obj is None:
            obj = make_object(spec.name, **spec.params())
            if spec.stand_m > 0:
                obj = on_stand(obj, spec.stand_m)
        if offset_hand_m is None:
            offset_hand_m = spec.offset_m or GRASP_OFFSET_FOR_OBJECT.get(spec.name, (0.0, 0.0, 0.0))
        return cls(obj, clock, start_s=start_s, duration_s=duration_s, offset_hand_m=offset_hand_m)

    def hand_config(self, base=None):
        """``base`` (a ``SimHandConfig``, default one) whose scene starts the wrist above
        the grasp pose."""
        base = base or SimHandConfig()
        return replace(base, scene=replace(base.scene, wrist_pos_m=tuple(self.above_pos_m),
                                           wrist_quat_wxyz=tuple(self.quat_wxyz)))

    def __call__(self, k: int = 0) -> None:
        """Move the wrist along the approach (call every cycle; cheap once done)."""
        if self.done or self.driver is None or self.driver.data is None:
            return
        if self.start_s is None:  # from the first cycle of the hand node
            self.start_s = self.clock.now_s()
        s = min(max((self.clock.now_s() - self.start_s) / self.duration_s, 0.0), 1.0)
        self.driver.set_wrist_pose(self.above_pos_m + s * (self.grasp_pos_m - self.above_pos_m), self.quat_wxyz)
        self.done = s >= 1.0


# --------------------------------------------------------------------------- virtual calibration

class CalibrationScript:
    """The virtual operator's intention during ``teleop.calibration.ROUTINE``: per step a
    reference posture (14,) [rad] its impedance follows, as fractions of the human ranges
    (``hardware.uhex_kinematics.HUMAN_*_RAD``)::

        open_hand         every joint at 0 (straight, adducted)
        fist              MCP/PIP 85 %, thumb MCP/IP 70 %, CMC flexion 40 %
        thumb_flexion     thumb MCP and IP swept 0 → 90 % over the step
        thumb_opposition  thumb CMC flexion and abduction swept 0 → 85 %
        spread            index and thumb MCP abductions: two cycles between 80 % of each limit
    """

    def __init__(self, start_s: float) -> None:
        self.lo, self.hi = HUMAN_LOWER_RAD, HUMAN_UPPER_RAD
        self.guide = GuidedCalibration(CalibrationRecorder())  # the routine's schedule, nothing recorded
        self.guide.start(start_s)
        self.end_s = self.guide.end_s

    def _set(self, q, names, fraction) -> None:
        for n in names:
            i = uhex.joint_index(n)
            q[i] = fraction * (self.hi[i] if fraction >= 0 else -self.lo[i])

    def reference(self, t_s: float):
        q = np.zeros(uhex.N_JOINTS)
        span = self.guide.span(t_s)
        if span is None:
            return q
        t0, t1, step = span
        name, s = step.name, (t_s - t0) / (t1 - t0)
        fingers = [f"{f}_{j}" for f in ("Index", "Middle", "Ring", "Little") for j in ("MCP_Flexion", "PIP_Flexion")]
        if name == "fist":
            self._set(q, fingers, 0.85)
            self._set(q, ("Thumb_MCP_Flexion", "Thumb_IP_Flexion"), 0.7)
            self._set(q, ("Thumb_CMC_Flexion",), 0.4)
        elif name == "thumb_flexion":
            self._set(q, ("Thumb_MCP_Flexion", "Thumb_IP_Flexion"), 0.9 * s)
        elif name == "thumb_opposition":
            self._set(q, ("Thumb_CMC_Flexion", "Thumb_CMC_Abduction"), 0.85 * s)
        elif name == "spread":
            self._set(q, ("Index_MCP_Abduction", "Thumb_MCP_Abduction"), 0.8 * np.sin(4 * np.pi * s))
        return q


def virtual_calibration(spec):
    """``calibrate(spec)`` for the sessions: the virtual operator, worn in a simulated exo
    (no torques), performs the calibration routine in lockstep while the session's
    ``CalibrationCollector`` follows it on EXO_JOINT_STATES; → ``(Calibration, MappingConfig)``."""
    clock, bus = SimClock(), LocalBus()
    operator = VirtualOperator(program=None)
    node = ExoNode(SimExo(operator=operator, clock=clock), bus, clock, base_config(spec.exo, ExoNodeConfig))
    collector = CalibrationCollector(bus, clock, spec.teleop.calibration)
    collector.start()
    script = CalibrationScript(clock.now_s())

    def intend(k: int) -> None:
        operator.q_ref_rad = script.reference(clock.now_s())

    try:
        run_lockstep([node], clock, collector.duration_s + 0.05, on_cycle=intend)
        return collector.result(spec.operator.id)
    finally:
        node.close()
        bus.close()


def sim_damping_caps(rate_hz: float = 1000.0) -> tuple[float, ...]:
    """Per-port passivity damping caps [N m s/rad] for the virtual operator worn in the sim
    exo: ``teleop.passivity.damping_cap_nm_s_rad`` (half the discrete stability limit of a
    held damper) of each finger's linkage Jacobian and the operator's joint inertias, the
    smallest over open, half and fully flexed poses (≈ 0.028 thumb, 0.041 fingers; the
    ``PassivityConfig`` default 0.01 is 3-4 times lower). A cap from the operator's
    damping as well, about 1.6 times higher, made the thumb port chatter at the sampling
    rate in the delayed high-gain test, so the inertia-only bound is used."""
    kin, inertia = UHexKinematics(), np.asarray(OperatorConfig().inertia_kg_m2)
    caps = np.full(uhex.N_ACTUATORS, np.inf)
    for q in (np.zeros(uhex.N_JOINTS), np.full(uhex.N_JOINTS, 0.5), np.full(uhex.N_JOINTS, 1.0)):
        for i, (f, j) in enumerate(zip(uhex.FINGERS, kin.torque_jacobians(q))):
            caps[i] = min(caps[i], damping_cap_nm_s_rad(j, inertia[kin.joint_slices[f]], 1.0 / rate_hz))
    return tuple(round(float(c), 5) for c in caps)
