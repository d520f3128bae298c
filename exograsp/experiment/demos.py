"""Grasp demonstrations of a category's training objects through the real teleop loop.

For each training ``SimObject`` the virtual operator, worn in the simulated U-HEx, runs its
program for the category in a lockstep session (exo node + passivity, teleop node with
force feedback, sim hand node; ``exograsp.lockstep.LockstepSession``) while the recorder
writes every topic to an MCAP file; ``recordings.export.rows_of`` then takes one row per
stable-grasp mark, exactly as ``exograsp export`` does. The operator grasps each object one
of the category's ways (``GRASP_TYPES``: a small ball with the fingertips, since a palm-down
power grasp would put the open thumb into the table); the wrist is placed by
``sim_scenario.WristApproach`` with that type's grasp offset; its grasp pose (object at the
table origin) is what the type's grasp frame is learned from.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from exograsp import sim_scenario
from exograsp.build import SceneOverride
from exograsp.lockstep import LockstepSession
from exograsp.spec_io import load_spec
from learning.grasp_frame import STANDOFF_M
from recordings.export import ExportFilter, rows_of
from recordings.reader import Recording
from recordings.recorder import Recorder
from sim_backend import cli as sim_cli
from sim_backend.objects import make_sphere
from sim_backend.postures.loader import load_program
from sim_backend.scene import SceneConfig, palm_down_quat_wxyz
from sim_backend.svh_model import urdf_path
from sim_backend.table_clearance import open_hand_table_distance_m
from sim_backend.virtual_operator import VirtualOperator

@dataclass(frozen=True)
class DemoGraspType:
    """One way the operator grasps a category's objects: ``name``, the operator's ``program``
    (``sim_backend/postures/programs``), the wrist's grasp offset in the hand frame [m] (see
    ``sim_scenario``) and ``press`` (its execution: ``learning.grasp_types.GraspType``).
    ``palm_above_table_m`` (None: the offset's own height) holds the palm face at
    ``palm_above_table_m + palm_rise_per_top * (top - PALM_REFERENCE_TOP_M)`` above the table."""

    name: str
    program: str
    offset_hand_m: tuple[float, float, float]
    press: bool = True
    palm_above_table_m: float | None = None
    palm_rise_per_top: float = 0.0

    def palm_height_m(self, obj) -> float | None:
        """The palm face's height above the table for ``obj`` [m] (None: not held at a height)."""
        if self.palm_above_table_m is None:
            return None
        top_m = float(obj.vertices_m[:, 2].max())
        return self.palm_above_table_m + self.palm_rise_per_top * (top_m - PALM_REFERENCE_TOP_M)

    def offset_for(self, obj) -> tuple[float, float, float]:
        """The hand-frame grasp offset for ``obj``: ``offset_hand_m``, its palm-normal (y)
        component replaced where the palm face is held at ``palm_height_m`` above the table
        (``sim_backend.cli.grasp_wrist_pos_m``: palm face = table + top + y - PRESS_M)."""
        palm_m = self.palm_height_m(obj)
        if palm_m is None:
            return self.offset_hand_m
        top_m = float(obj.vertices_m[:, 2].max())
        x, _, z = self.offset_hand_m
        return (x, palm_m - top_m + sim_cli.PRESS_M, z)


#: The object top at which a held palm height is ``palm_above_table_m`` [m] (a 3 cm ball's).
PALM_REFERENCE_TOP_M = 0.060


#: The operator's grasp types per category, in order of preference. A small ball's top is too
#: low for the palm-down power grasp (the open thumb would reach the table at its pre-grasp
#: pose): the operator takes it with the fingertips (a quadpod), the palm face 7.2 cm above the
#: table for a 3 cm ball and 0.33 mm higher per mm of lower top (7.7 cm for a 2.25 cm ball). On
#: the validation balls, lifted with the learned grasp of a model demonstrated at 7.2 cm, the
#: balls of 22-24 mm held 5 mm higher and slipped at 7.2 cm; of a model demonstrated at 7.7 cm,
#: those of 30-31 mm missed or slipped.
GRASP_TYPES = {
    "sphere": (DemoGraspType("power", "power_sphere_firm", sim_scenario.GRASP_OFFSET_FOR_OBJECT["sphere"]),
               DemoGraspType("precision", "quadpod_firm", (-0.01, 0.0, 0.02), press=False, palm_above_table_m=0.072,
                             palm_rise_per_top=-0.33)),
    "glass": (DemoGraspType("wrap", "glass_wrap", (0.0, 0.0, 0.0)),),
    "mug": (DemoGraspType("wrap", "mug_wrap", (0.0, 0.0, 0.0)),),
}
#: The open hand's least distance to the table at a type's pre-grasp pose for the operator to take it [m].
TABLE_CLEARANCE_M = 0.005


def choose_grasp_type(obj, category: str) -> DemoGraspType:
    """The operator's choice for ``obj``: the category's first type whose pre-grasp pose
    (grasp pose + ``STANDOFF_M``, object at the table origin) keeps the open hand
    ``TABLE_CLEARANCE_M`` above the table; the last type when none does."""
    table_z = SceneConfig().table_top_z_m
    kinds = GRASP_TYPES[category]
    for kind in kinds[:-1]:
        pre = sim_cli.grasp_wrist_pos_m(obj, table_z, kind.offset_for(obj)) + [0.0, 0.0, STANDOFF_M]
        if open_hand_table_distance_m(pre, palm_down_quat_wxyz(), table_z) >= TABLE_CLEARANCE_M:
            return kind
    return kinds[-1]


@dataclass(frozen=True)
class Demonstration:
    """One exported stable grasp: ``channel_q_rad`` (9,) the hand's posture at the mark,
    ``channel_current_a`` (9,), the object's name, the wrist's grasp position (3,) [m] (object
    at the table origin, palm down), its recording and label, and the operator's grasp type."""

    object_name: str
    channel_q_rad: np.ndarray
    channel_current_a: np.ndarray
    wrist_pos_m: np.ndarray
    recording: Path
    label: str
    grasp_type: str = ""


def demonstrate(obj, category: str, out_dir: Path, calibration_dir: Path, seed: int = 0,
                repetitions: int = 1, approach_s: float = 0.5) -> list[Demonstration]:
    """Teleoperate grasps of ``obj`` (a ``SimObject``) in lockstep, the grasp type the operator
    chooses for it (:func:`choose_grasp_type`), record them to ``out_dir/<obj.name>.mcap`` and
    return the exported stable grasps (possibly none)."""

    kind = choose_grasp_type(obj, category)
    program = load_program(kind.program)
    program = replace(program, seed=program.seed + int(seed),
                      steps=tuple(replace(s, repetitions=repetitions) for s in program.steps[:1]))
    step = program.steps[0]
    per_try = step.approach_s + step.timeout_s + step.hold_s + step.release_s + step.rest_s
    duration_s = approach_s + 0.3 + repetitions * (1 + step.max_redos) * per_try
    demos = _session(program, obj, category, out_dir / f"{obj.name}.mcap", calibration_dir, seed, duration_s,
                     kind.offset_for(obj), approach_s)
    return [replace(d, grasp_type=kind.name) for d in demos]


def demonstrate_taxonomy(out_dir: Path, calibration_dir: Path, seed: int = 0) -> list[Demonstration]:
    """The paper's synergy session: the operator's ``taxonomy`` program (26 feasible Feix
    grasps and 5 open configurations, in free air: the scene's only object, a 1 cm ball,
    lies 30 cm below the hand) teleoperated in lockstep and recorded to
    ``out_dir/taxonomy.mcap``; returns its exported postures."""

    program = replace(load_program("taxonomy"), seed=load_program("taxonomy").seed + int(seed))
    duration_s = 1.0 + sum(s.approach_s + s.close_s + s.timeout_s / 2 + s.hold_s + s.release_s + s.rest_s
                           for s in program.steps)
    ball = replace(make_sphere(0.005, 0.01), name="taxonomy_free_air")
    return _session(program, ball, "taxonomy", out_dir / "taxonomy.mcap", calibration_dir, seed, duration_s,
                    (0.0, 0.3, 0.0), 0.5)


def _session(program, obj, category: str, path: Path, calibration_dir: Path, seed: int, duration_s: float,
             offset_hand_m, approach_s: float) -> list[Demonstration]:
    """Run ``program`` on ``obj`` in a recorded lockstep session until the program ends; the
    stable grasps as ``exograsp export`` takes them."""

    spec = load_spec(values={"session.duration_s": duration_s, "session.seed": int(seed),
                             "operator.calibration_dir": str(calibration_dir), "scenario.approach_s": approach_s})
    offset = tuple(float(v) for v in offset_hand_m)
    scene = SceneOverride(obj=obj, offset_hand_m=offset, operator=VirtualOperator(program))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)

    def recorder(bus, clock, metadata):
        metadata = dict(metadata, object={"name": obj.name, "category": category,
                                          "params": json.dumps(obj.params, default=str)},
                        session=dict(metadata.get("session", {}), program=program.name))
        return Recorder(bus, path, metadata, clock, urdf=urdf_path())

    with LockstepSession(spec, recorder_factory=recorder, trace=False, scene=scene) as session:
        operator = scene.operator

        def stop_when_done(k: int) -> None:
            if operator.done:
                raise _Done

        try:
            session.run(on_cycle=stop_when_done)
        except _Done:
            pass
    with Recording(path) as rec:
        rows, _ = rows_of(rec, ExportFilter(outcome="success"))
    wrist = sim_scenario.WristApproach(obj, None, offset_hand_m=offset).grasp_pos_m
    return [Demonstration(obj.name, np.asarray(r["channel_q_rad"]), np.asarray(r["channel_current_a"]),
                          wrist.copy(), path, r["label"]) for r in rows]


class _Done(Exception):
    """The operator's program has ended: stop the lockstep run."""
