"""``exograsp demos taxonomy``: the taxonomy demonstrations of the synergy space (paper Sec. IV).

The virtual operator teleoperates the simulated SVH through the real teleop loop (the
lockstep session: exo node with passivity, teleop node with force feedback, hand node),
once per posture of the ``taxonomy`` program (26 SVH-feasible Feix grasps, 5 open
configurations). Each posture gets its own recorded session, on the object
``sim_backend/postures/taxonomy_objects.toml`` names for it, placed in the hand by
``placement`` (or in free air); the operator's ``stable_grasp`` event marks it and its
label (``feix_01_large_diameter``, ``open_spread``) names the episode, so
``exograsp export DIR --out DEMO`` gives one row per posture.

Reach: the hand's recorded channel positions q at the mark against the posture file's
operator joints mapped to the hand, ``q* = JointMapping.map(posture)`` (the session's
calibration); ``DIR/reach.json`` holds, per posture, q, q*, q - q* and the outcome.
"""

from __future__ import annotations

import io
import json
import math
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from exograsp.lockstep import LockstepSession
from exograsp.session import RealtimeSession
from exograsp.sim_scenario import virtual_calibration
from exograsp.spec_io import load_spec
from hardware import svh
from hardware.config import read_toml_table
from recordings.export import rows_of
from recordings.reader import Recording
from recordings.recorder import Recorder, new_session_id
from sim_backend import cli as sim_cli
from sim_backend.hand_pose import TIP_FINGERS, HandPose
from sim_backend.objects import make_object, on_stand
from sim_backend.postures import TAXONOMY_OBJECTS
from sim_backend.postures.loader import PostureLibrary, load_program
from sim_backend.svh_description import RADIUS_M
from sim_backend.svh_model import urdf_path
from teleop.calibration import toml_value

REACH_NAME = "reach.json"
#: Default stand height of the objects [m]: the palm-down hand's fingers clear the table.
STAND_M = 0.06
#: Smallest radius of a sized ``tips`` object [m].
MIN_RADIUS_M = 0.01
#: Seconds of simulated time per lockstep chunk while waiting for the operator to finish.
CHUNK_S = 0.5


class DemoError(Exception):
    """A bad demonstration table or request (message says what was expected)."""


@dataclass(frozen=True)
class DemoObject:
    """The object of one posture: ``kind`` sphere | cylinder | none, its ``params``
    (``sim_backend.objects.make_<kind>`` keywords), ``place`` palm | tips, the ``fingers``
    whose tips centre a ``tips`` object, ``offset_m`` (3,) hand frame [m], ``stand_m``: height
    of the stand it sits on (``sim_backend.objects.on_stand``; 0 = on the table)."""

    kind: str = "none"
    params: dict = field(default_factory=dict)
    place: str = "palm"
    fingers: tuple[str, ...] = ()
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stand_m: float = 0.0


def load_objects(path: str | Path = TAXONOMY_OBJECTS) -> dict[str, DemoObject]:
    """Posture name -> ``DemoObject`` from the table (see the TOML's header)."""

    data = read_toml_table(path, what="taxonomy object table", error=DemoError)
    out: dict[str, DemoObject] = {}
    for k, e in enumerate(data.get("posture", [])):
        where = f"{Path(path).name} [[posture]] #{k + 1} ({e.get('name', '?')})"
        keys = ("name", "object", "params", "place", "fingers", "offset_m", "stand_m")
        if set(e) - set(keys) or "name" not in e:
            raise DemoError(f"{where}: expected keys {', '.join(keys)}; got {sorted(e)}")
        obj = DemoObject(kind=e.get("object", "none"), params=dict(e.get("params", {})), place=e.get("place", "palm"),
                         fingers=tuple(e.get("fingers", ())), offset_m=tuple(float(x) for x in e.get("offset_m", (0, 0, 0))),
                         stand_m=float(e.get("stand_m", STAND_M)))
        if obj.kind not in ("none", "sphere", "cylinder") or obj.place not in ("palm", "tips"):
            raise DemoError(f"{where}: object must be none|sphere|cylinder and place palm|tips, "
                            f"got {obj.kind!r} / {obj.place!r}")
        if obj.place == "tips" and (len(obj.fingers) < 2 or set(obj.fingers) - set(TIP_FINGERS)):
            raise DemoError(f"{where}: place = 'tips' needs >= 2 fingers of {', '.join(TIP_FINGERS)}, got {obj.fingers}")
        if len(obj.offset_m) != 3:
            raise DemoError(f"{where}: offset_m must be 3 numbers [m], got {obj.offset_m}")
        out[e["name"]] = obj
    return out


def placement(spec: DemoObject, q_target_rad, pose=None):
    """``(SimObject | None, offset_hand_m (3,))`` for ``WristApproach``: ``palm`` keeps the
    smoke grasp pose (+ ``offset_m``); ``tips`` moves the object's centre to the centroid c
    of the tips of ``spec.fingers`` with the hand at ``q_target_rad`` (9,), and, when no
    size is given, sizes it to touch them: r = mean |tip - c| - finger radius (>= ``MIN_RADIUS_M``)."""

    if spec.kind == "none":
        return None, np.zeros(3)
    params = dict(spec.params)
    offset = np.asarray(spec.offset_m, float)
    make = lambda: on_stand(make_object(spec.kind, **params), spec.stand_m) if spec.stand_m > 0 else make_object(spec.kind, **params)
    if spec.place == "palm":
        return make(), offset
    pose = (pose or HandPose()).set(q_target_rad)
    tips = np.array([pose.tip_m(f) for f in spec.fingers])
    centre = tips.mean(axis=0)
    if "radius_m" not in params:
        reach = float(np.mean(np.linalg.norm(tips - centre, axis=1)))
        params["radius_m"] = max(reach - float(np.mean([RADIUS_M[f] for f in spec.fingers])), MIN_RADIUS_M)
    obj = make()
    # grasp_wrist_pos_m puts grasp_h at half the object's height: move the object's centre to c instead
    top_z, lo_z = float(obj.vertices_m[:, 2].max()), float(obj.vertices_m[:, 2].min())
    grasp_h = np.array([sim_cli.GRASP_X_M, sim_cli.PALM_FACE_Y_M + 0.5 * top_z - sim_cli.PRESS_M, sim_cli.GRASP_Z_M])
    centre_shift_hand = np.array([0.0, -(0.5 * (top_z + lo_z) - 0.5 * top_z), 0.0])  # world +z is hand -y
    return obj, centre - grasp_h + offset - centre_shift_hand


@dataclass
class PostureRun:
    """One posture's demonstration: where it was recorded and how close the hand came."""

    label: str
    name: str
    kind: str  # grasp | open
    object: str
    recording: str
    outcome: str
    marked: bool
    q_rad: list | None  # recorded channel positions at the mark (9,)
    q_target_rad: list  # posture mapped to the hand (9,)
    wall_s: float
    sim_s: float
    events: list = field(default_factory=list)
    object_attempt: dict | None = None  # the failed attempt on the object, when redone in free air

    @property
    def error_rad(self) -> np.ndarray | None:
        return None if self.q_rad is None else np.asarray(self.q_rad) - np.asarray(self.q_target_rad)

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        e = self.error_rad
        d["error_deg"] = None if e is None else [round(math.degrees(x), 3) for x in e]
        d["max_error_deg"] = None if e is None else round(float(np.degrees(np.max(np.abs(e)))), 3)
        return d


def taxonomy_steps(only=None):
    """The ``taxonomy`` program and its steps (``only``: posture names / labels / Feix ids to keep)."""

    library = PostureLibrary()
    program = load_program("taxonomy", library)
    steps = list(program.steps)
    if only:
        keys = {str(k) for k in only}
        posture = lambda s: library.grasp(s.grasp) if s.grasp else library.open_configuration(s.open)
        steps = [s for s in steps if keys & {posture(s).name, posture(s).label, str(posture(s).id if s.grasp else "")}]
        found = {posture(s).name for s in steps} | {posture(s).label for s in steps} | {str(posture(s).id) for s in steps if s.grasp}
        if keys - found:
            raise DemoError(f"--only: no taxonomy posture {sorted(keys - found)}; valid: names, labels or Feix ids "
                            f"of {', '.join(s.grasp or s.open for s in program.steps)}")
    return library, program, steps


def program_toml(name: str, step, program) -> str:
    """The one-step program of a posture, as a TOML file ``load_program`` reads: ``step``'s
    fields, the taxonomy program's seed, posture variation and start (the session's
    ``session.seed`` is added to the seed by the operator's builder)."""


    lines = [f"name = {toml_value(name)}", f"seed = {program.seed}",
             f"variation_deg = {program.variation_deg!r}", f"start = {toml_value(program.start)}", "", "[[step]]"]
    lines += [f"{f.name} = {toml_value(getattr(step, f.name))}" for f in fields(step)]
    return "\n".join(lines) + "\n"


def run_posture(step, library, program, out_dir: Path, objects: dict[str, DemoObject], seed: int = 0,
                pose=None, free_air: bool = False, spec_path=None, sets=(), realtime: bool = False) -> PostureRun:
    """Record one posture: a lockstep session (built from its ``SessionSpec``: ``spec_path``,
    ``sets``, then this posture's program, object and calibration folder) whose operator runs
    ``step`` alone (the program's timing, seed + ``seed``), on its object (``free_air``:
    without it); returns its ``PostureRun``."""

    posture = library.grasp(step.grasp) if step.grasp else library.open_configuration(step.open)
    spec_obj = objects.get(posture.name, DemoObject()) if posture.kind == "grasp" and not free_air else DemoObject()
    step = replace(step, require_force=spec_obj.kind != "none")  # grasps on an object are marked by the felt force
    programs = out_dir / "programs"
    programs.mkdir(parents=True, exist_ok=True)
    program_path = programs / f"{posture.label}.toml"
    program_path.write_text(program_toml(f"taxonomy:{posture.name}", step, program))
    values = {"session.duration_s": CHUNK_S, "scenario.program": str(program_path),
              "operator.calibration_dir": str(out_dir / "calibration"), "session.seed": int(seed)}
    spec = load_spec(spec_path, sets, values={**values, "scenario.object.name": "none"})
    session = LockstepSession(spec, trace=False)  # calibrates the operator when its file is missing
    target = session.teleop.laws.mapping.map(posture.q_rad)  # q*: the posture through the session's mapping
    session.close()
    obj, offset = placement(spec_obj, target, pose)
    if obj is not None:
        obj_values = {f"scenario.object.{k}": v for k, v in spec_obj.params.items()}
        obj_values.update({"scenario.object.name": spec_obj.kind, "scenario.object.stand_m": spec_obj.stand_m,
                           "scenario.object.offset_m": [float(x) for x in offset]})
        if "radius_m" in obj.params:
            obj_values["scenario.object.radius_m"] = float(obj.params["radius_m"])
        spec = load_spec(spec_path, sets, values={**values, **obj_values})
    path = out_dir / f"{new_session_id()}_{posture.label}.mcap"

    def recorder(bus, clock, metadata):
        metadata["object"].update(place=spec_obj.place, fingers=",".join(spec_obj.fingers))
        metadata["demonstration"] = {"label": posture.label, "feix_id": posture.id if posture.kind == "grasp" else 0,
                                     "posture": posture.name, "kind": posture.kind,
                                     "q_target_rad": [float(x) for x in target]}
        return Recorder(bus, path, metadata, clock, urdf=Path(urdf_path()))

    limit_s = (1 + step.max_redos) * (step.rest_s + step.approach_s + step.timeout_s + step.hold_s
                                      + step.release_s + step.close_s) + 2.0
    t0 = time.perf_counter()
    if realtime:  # one process per node on loopback Zenoh, for the worst-case duration
        path, sim_s, events = _run_realtime(replace(spec, session=replace(spec.session, duration_s=limit_s)),
                                            out_dir, posture.label)
    else:
        with LockstepSession(spec, recorder_factory=recorder, trace=False) as session:
            operator = session.built.operator_events.operator
            sim_s = 0.0
            while not operator.done and sim_s < limit_s:
                session.run(CHUNK_S)
                sim_s += CHUNK_S
            events = [e for e in session.events if e.get("source") == "operator"]
    wall_s = time.perf_counter() - t0
    q, outcome = _recorded_posture(path, posture.label)
    return PostureRun(label=posture.label, name=posture.name, kind=posture.kind, object=_describe(obj),
                      recording=path.name, outcome=outcome, marked=q is not None,
                      q_rad=None if q is None else [float(x) for x in q], q_target_rad=[float(x) for x in target],
                      wall_s=round(wall_s, 3), sim_s=sim_s, events=[e.get("kind") for e in events])


def _run_realtime(spec, out_dir: Path, label: str):
    """A real-time session of ``spec`` (``exograsp.session.RealtimeSession``) recorded as
    ``out_dir/<session-id>_<label>.mcap``: ``(recording, duration_s, operator event kinds)``."""


    session = RealtimeSession(spec, out_dir=out_dir, session_id=f"{new_session_id()}_{label}",
                              calibrate=virtual_calibration, status_stream=io.StringIO())
    result = session.run()
    if result.died or result.recording is None:
        raise DemoError(f"{label}: the real-time session failed (nodes that died: {result.died}); "
                        f"see the node logs in {out_dir}")
    events = [e for e in result.events if e.get("source") == "operator"]
    return Path(result.recording), spec.session.duration_s, events


def _recorded_posture(path: Path, label: str):
    """(channel positions (9,) at the last stable mark of a kept episode | None, outcome)."""

    with Recording(path) as rec:
        rows, _ = rows_of(rec)
        outcomes = [ep.outcome for ep in rec.episodes()]
    rows = [r for r in rows if r["label"] == label]
    if not rows:
        return None, outcomes[-1] if outcomes else "no episode"
    return np.asarray(rows[-1]["channel_q_rad"]), rows[-1]["outcome"]


def _describe(obj) -> str:
    if obj is None:
        return "free air"
    return obj.name + "(" + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                      for k, v in obj.params.items()) + ")"


def run_taxonomy(out_dir: str | Path, seed: int = 0, only=None, progress: bool = True,
                 objects_path: str | Path = TAXONOMY_OBJECTS, free_air_retry: bool = True,
                 spec_path=None, sets=(), realtime: bool = False) -> list[PostureRun]:
    """Every posture of the taxonomy program (or ``only`` those), one recording each in
    ``out_dir``, the sessions built from the spec ``spec_path`` with ``sets`` (defaults
    without); the operator calibrates in the first session (``out_dir/calibration``);
    writes ``out_dir/reach.json`` and returns the runs. A grasp that is not
    marked on its object is, with ``free_air_retry``, demonstrated again in free air (its
    failed recording moved to ``out_dir/failed/``, its outcome kept in ``object_attempt``)."""


    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    objects = load_objects(objects_path)
    library, program, steps = taxonomy_steps(only)
    unknown = set(objects) - {s.grasp for s in program.steps if s.grasp}
    if unknown:
        raise DemoError(f"{objects_path}: postures {sorted(unknown)} are not grasps of the taxonomy program")
    pose, runs = HandPose(), []
    kw = {"seed": seed, "pose": pose, "spec_path": spec_path, "sets": sets, "realtime": realtime}
    bar = tqdm(steps, desc="taxonomy", unit="posture", disable=not progress)
    for step in bar:
        bar.set_postfix_str(step.grasp or step.open)
        run = run_posture(step, library, program, out_dir, objects, **kw)
        if not run.marked and run.kind == "grasp" and free_air_retry:
            (out_dir / "failed").mkdir(exist_ok=True)
            (out_dir / run.recording).rename(out_dir / "failed" / run.recording)
            attempt = {"object": run.object, "outcome": run.outcome, "recording": f"failed/{run.recording}"}
            run = run_posture(step, library, program, out_dir, objects, free_air=True, **kw)
            run.object_attempt = attempt
        runs.append(run)
    (out_dir / REACH_NAME).write_text(json.dumps(
        {"seed": seed, "channels": list(svh.CHANNEL_NAMES), "postures": [r.as_dict() for r in runs]}, indent=1))
    return runs
