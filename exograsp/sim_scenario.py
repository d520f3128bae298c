"""How a simulated session is set up (app layer): the parts ``teleop`` gets injected when
a device is the simulation's.

- the wrist of the sim hand approaches the object (``WristApproach``; the operator's arm,
  which the U-HEx does not sense), with a per-object grasp offset;
- the virtual operator runs the program for the object (``PROGRAM_FOR_OBJECT``), its
  posture variations drawn with the program's seed + the session seed (``sim_exo``);
- when the operator has no stored calibration it performs the calibration routine in
  lockstep, worn in a sim exo (``virtual_calibration``, ``CalibrationScript``);
- the passivity damping is capped per port from the operator's inertias (``sim_damping_caps``).

``resolve(config)`` fills the config's simulated choices; ``lockstep_parts`` /
``realtime_parts`` are the factories for ``exograsp.lockstep.LockstepSession`` /
``exograsp.session.RealtimeSession``. Heavy imports happen inside the functions.
"""

from __future__ import annotations

from dataclasses import replace

#: Where the simulated wrist puts each object relative to ``exograsp sim smoke``'s grasp
#: pose, in the hand frame [m] (x across the fingers, z along them): the sphere sits 1 cm
#: towards the index and 2 cm further out, so that index and middle wrap it too.
GRASP_OFFSET_FOR_OBJECT = {"sphere": (-0.01, 0.0, 0.02)}

#: The virtual operator's program for each object (``sim_backend/postures/programs``).
PROGRAM_FOR_OBJECT = {"sphere": "power_sphere", "glass": "glass_wrap"}


def resolve(config):
    """``config`` (``SessionConfig``) with the simulation's choices for a sim exo: the
    program for the object and the per-port damping caps, each unless given."""
    if config.exo_driver != "sim":
        return config
    if not config.program:
        config = replace(config, program=PROGRAM_FOR_OBJECT.get(config.object_name, "power_sphere"))
    if not config.passivity_max_damping_nm_s_rad:
        config = replace(config, passivity_max_damping_nm_s_rad=sim_damping_caps(config.exo_rate_hz))
    return config


def lockstep_parts(config) -> dict:
    """``LockstepSession`` keyword arguments for the simulated devices of a resolved config:
    ``hand_factory`` (sim hand), ``calibrate`` and ``exo_factory`` (sim exo)."""
    parts: dict = {}
    if config.hand_driver == "sim":
        parts["hand_factory"] = sim_hand_factory(config, config.approach_s)
    if config.exo_driver == "sim":
        parts["calibrate"] = virtual_calibration
        parts["exo_factory"] = sim_exo_factory(config)
    return parts


def realtime_parts(config) -> dict:
    """``RealtimeSession`` keyword arguments: ``calibrate`` for a sim exo (the nodes are
    processes; ``node hand --grasp-approach`` and ``node exo --seed`` do the rest)."""
    return {"calibrate": virtual_calibration} if config.exo_driver == "sim" else {}


def sim_hand_factory(config, approach_s: float = 0.5):
    """``hand_factory`` for ``LockstepSession``: a SimHand placed by ``WristApproach``."""
    from sim_backend.objects import make_object

    obj = make_object(config.object_name)

    def factory(clock):
        approach = WristApproach.for_object(config.object_name, obj, clock, start_s=0.0, duration_s=approach_s)
        return approach.make_driver(obj), approach

    return factory


def seeded_operator(program: str, seed: int):
    """The ``VirtualOperator`` running ``program`` whose posture variations are drawn with
    the program's seed + ``seed`` (``seed`` 0: the program as written)."""
    from sim_backend.postures.loader import load_program
    from sim_backend.virtual_operator import VirtualOperator

    prog = load_program(program)
    return VirtualOperator(replace(prog, seed=prog.seed + int(seed)))


def sim_exo(program: str, seed: int, clock):
    """The SimExo worn by ``seeded_operator(program, seed)``."""
    from sim_backend.sim_exo import SimExo

    return SimExo(operator=seeded_operator(program, seed), clock=clock)


def sim_exo_factory(config):
    """``exo_factory`` for ``LockstepSession``: ``sim_exo(config.program, config.seed)``."""
    return lambda clock: sim_exo(config.program, config.seed, clock)


def approach_node_hooks(object_name: str, approach_s: float):
    """``NodeHooks`` of ``node hand --grasp-approach``: the SimHand is built with its wrist
    above ``object_name`` and ``WristApproach`` lowers it from 0.2 s after the start."""
    from sim_backend.objects import make_object
    from exograsp.node_cli import NodeHooks

    obj, approach = make_object(object_name), []

    def driver_kwargs(kwargs, clock):
        approach.append(WristApproach.for_object(object_name, obj, clock, clock.now_s() + 0.2, approach_s))
        return {**kwargs, "obj": obj, "config": approach[0].hand_config(kwargs.get("config"))}

    def on_cycle(node, bus, clock):
        approach[0].driver = node.driver
        return approach[0]

    return NodeHooks(driver_kwargs=driver_kwargs, on_cycle=on_cycle)


def seeded_exo_hooks(program: str, seed: int):
    """``NodeHooks`` of ``node exo --program P --seed N``: the SimExo gets
    ``seeded_operator(P, N)`` instead of the program name."""
    from exograsp.node_cli import NodeHooks

    def driver_kwargs(kwargs, clock):
        return {**{k: v for k, v in kwargs.items() if k != "program"}, "operator": seeded_operator(program, seed)}

    return NodeHooks(driver_kwargs=driver_kwargs)


# --------------------------------------------------------------------------- simulated wrist
class WristApproach:
    """Places the simulated SVH for a grasp: the wrist starts ``clearance_m`` above the
    grasp pose of the object (palm down, fingers open around it) and descends to it during
    ``[start_s, start_s + duration_s]`` (the operator's arm, which the U-HEx does not sense).

    The grasp pose is the one of ``exograsp sim smoke`` (``sim_backend.cli`` constants):
    the object's centre under the proximal phalanges, pressed lightly into the palm."""

    def __init__(self, obj, clock, start_s: float = 0.0, duration_s: float = 0.5, clearance_m: float = 0.08,
                 offset_hand_m=(0.0, 0.0, 0.0)) -> None:
        import numpy as np

        from sim_backend import cli as sim_cli
        from sim_backend.scene import SceneConfig, palm_down_quat_wxyz

        self.grasp_pos_m = sim_cli.grasp_wrist_pos_m(obj, SceneConfig().table_top_z_m, offset_hand_m)
        self.above_pos_m = self.grasp_pos_m + np.array([0.0, 0.0, clearance_m])
        self.quat_wxyz = np.array(palm_down_quat_wxyz())
        self.clock, self.start_s, self.duration_s = clock, start_s, duration_s
        self.driver = None
        self.done = False

    @classmethod
    def for_object(cls, name: str, obj, clock, start_s: float, duration_s: float) -> "WristApproach":
        """The approach onto object ``name`` (``obj`` its ``SimObject``) with its grasp offset."""
        return cls(obj, clock, start_s=start_s, duration_s=duration_s,
                   offset_hand_m=GRASP_OFFSET_FOR_OBJECT.get(name, (0.0, 0.0, 0.0)))

    def hand_config(self, base=None):
        """``base`` (a ``SimHandConfig``, default one) whose scene starts the wrist above
        the grasp pose."""
        from sim_backend.sim_hand import SimHandConfig

        base = base or SimHandConfig()
        return replace(base, scene=replace(base.scene, wrist_pos_m=tuple(self.above_pos_m),
                                           wrist_quat_wxyz=tuple(self.quat_wxyz)))

    def make_driver(self, obj):
        from sim_backend.sim_hand import SimHand

        self.driver = SimHand(self.hand_config(), obj=obj, clock=self.clock)
        return self.driver

    def __call__(self, k: int = 0) -> None:
        """Move the wrist along the approach (call every cycle; cheap once done)."""
        if self.done or self.driver is None or self.driver.data is None:
            return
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
        from hardware.uhex_kinematics import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD
        from teleop.calibration import CalibrationRecorder, GuidedCalibration

        self.lo, self.hi = HUMAN_LOWER_RAD, HUMAN_UPPER_RAD
        self.guide = GuidedCalibration(CalibrationRecorder())  # the routine's schedule, nothing recorded
        self.guide.start(start_s)
        self.end_s = self.guide.end_s

    def _set(self, q, names, fraction) -> None:
        from hardware import uhex

        for n in names:
            i = uhex.joint_index(n)
            q[i] = fraction * (self.hi[i] if fraction >= 0 else -self.lo[i])

    def reference(self, t_s: float):
        import numpy as np

        from hardware import uhex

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


def virtual_calibration(config):
    """``calibrate()`` for the sessions: the virtual operator, worn in a simulated exo
    (no torques), performs the calibration routine in lockstep while the session's
    ``CalibrationCollector`` follows it on EXO_JOINT_STATES; → ``(Calibration, MappingConfig)``."""
    from hardware.clock import SimClock
    from sim_backend.sim_exo import SimExo
    from sim_backend.virtual_operator import VirtualOperator
    from teleop.bus import LocalBus
    from teleop.nodes import ExoNode, ExoNodeConfig
    from teleop.runner import run_lockstep
    from teleop.operator_calibration import CalibrationCollector

    clock, bus = SimClock(), LocalBus()
    operator = VirtualOperator(program=None)
    node = ExoNode(SimExo(operator=operator, clock=clock), bus, clock, ExoNodeConfig(rate_hz=config.exo_rate_hz))
    collector = CalibrationCollector(bus, clock)
    collector.start()
    script = CalibrationScript(clock.now_s())

    def intend(k: int) -> None:
        operator.q_ref_rad = script.reference(clock.now_s())

    try:
        run_lockstep([node], clock, collector.duration_s + 0.05, on_cycle=intend)
        return collector.result(config.operator)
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
    import numpy as np

    from hardware import uhex
    from hardware.uhex_kinematics import UHexKinematics
    from sim_backend.virtual_operator import OperatorConfig
    from teleop.passivity import damping_cap_nm_s_rad

    kin, inertia = UHexKinematics(), np.asarray(OperatorConfig().inertia_kg_m2)
    caps = np.full(uhex.N_ACTUATORS, np.inf)
    for q in (np.zeros(uhex.N_JOINTS), np.full(uhex.N_JOINTS, 0.5), np.full(uhex.N_JOINTS, 1.0)):
        for i, (f, j) in enumerate(zip(uhex.FINGERS, kin.torque_jacobians(q))):
            caps[i] = min(caps[i], damping_cap_nm_s_rad(j, inertia[kin.joint_slices[f]], 1.0 / rate_hz))
    return tuple(round(float(c), 5) for c in caps)
