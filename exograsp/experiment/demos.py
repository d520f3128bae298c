"""Grasp demonstrations of a category's training objects through the real teleop loop.

For each training ``SimObject`` the virtual operator, worn in the simulated U-HEx, runs its
program for the category in a lockstep session (exo node + passivity, teleop node with
force feedback, sim hand node; ``exograsp.lockstep.LockstepSession``) while the recorder
writes every topic to an MCAP file; ``recordings.export.rows_of`` then takes one row per
stable-grasp mark, exactly as ``exograsp export`` does. The wrist is placed by
``sim_scenario.WristApproach`` with the category's grasp offset; its grasp pose (object at
the table origin) is what the grasp frame is learned from.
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
from recordings.export import ExportFilter, rows_of
from recordings.reader import Recording
from recordings.recorder import Recorder
from sim_backend.objects import make_sphere
from sim_backend.postures.loader import load_program
from sim_backend.svh_model import urdf_path
from sim_backend.virtual_operator import VirtualOperator

#: The operator's program per category (``sim_backend/postures/programs``).
PROGRAM_FOR_CATEGORY = {"sphere": "power_sphere_firm", "glass": "glass_wrap", "mug": "mug_wrap"}
#: The wrist's grasp offset per category in the hand frame [m] (see ``sim_scenario``).
OFFSET_FOR_CATEGORY = {"sphere": sim_scenario.GRASP_OFFSET_FOR_OBJECT["sphere"], "glass": (0.0, 0.0, 0.0),
                       "mug": (0.0, 0.0, 0.0)}


@dataclass(frozen=True)
class Demonstration:
    """One exported stable grasp: ``channel_q_rad`` (9,) the hand's posture at the mark,
    ``channel_current_a`` (9,), the object's name, the wrist's grasp position (3,) [m] (object
    at the table origin, palm down), its recording and label."""

    object_name: str
    channel_q_rad: np.ndarray
    channel_current_a: np.ndarray
    wrist_pos_m: np.ndarray
    recording: Path
    label: str


def demonstrate(obj, category: str, out_dir: Path, calibration_dir: Path, seed: int = 0,
                repetitions: int = 1, approach_s: float = 0.5) -> list[Demonstration]:
    """Teleoperate grasps of ``obj`` (a ``SimObject``) in lockstep, record them to
    ``out_dir/<obj.name>.mcap`` and return the exported stable grasps (possibly none)."""

    program = load_program(PROGRAM_FOR_CATEGORY[category])
    program = replace(program, seed=program.seed + int(seed),
                      steps=tuple(replace(s, repetitions=repetitions) for s in program.steps[:1]))
    step = program.steps[0]
    per_try = step.approach_s + step.timeout_s + step.hold_s + step.release_s + step.rest_s
    duration_s = approach_s + 0.3 + repetitions * (1 + step.max_redos) * per_try
    return _session(program, obj, category, out_dir / f"{obj.name}.mcap", calibration_dir, seed, duration_s,
                    OFFSET_FOR_CATEGORY[category], approach_s)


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
