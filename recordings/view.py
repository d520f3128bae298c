"""What the Rerun view draws from bus messages: one place for the live view and the replay.

``View.feed(topic, log_time_ns, msg)`` takes one decoded bus message (live: from a bus
subscriber; replay: from the recording, in log-time order) and buffers what it draws;
an entity's buffer is sent as one column chunk (``send_columns``) once it holds
``entity_rows`` rows, and ``flush()`` sends every buffer (also once ``chunk_rows`` rows are
buffered in all), so memory is bounded by those and not by the session's length. Chunks of
thousands of rows, not hundreds, matter for a long replay into a file: Rerun's file sink keeps
a manifest entry per chunk until the end (the .rrd footer), so many small chunks grow memory
linearly with the session (with 20 000 rows over ~130 entities: ~55 000 chunks, ~230 MB, per
10 minutes). Timeline ``session_time``: seconds from
``start_ns``. With ``rate_hz`` each topic is decimated to at most that rate (events and
status always pass). Entities (``ENTITIES`` lists the groups):

- ``hand/...`` the SVH URDF, animated at ``hand/joint_transforms/<joint>`` from
  ``hand/joint_states``; its root hangs under ``world/wrist`` (``hand/mount``).
- ``world/object``, ``world/wrist``: poses; ``world/object/shape`` a stand-in shape.
- ``plots/fingers/<finger>/{commanded,measured}/<channel>`` [rad]: hand commands vs
  channel positions; ``plots/contact_currents/<channel>`` [A];
  ``plots/torques/{reflected,actuator}/<name>`` [N m] (feedback, exo motor states);
  ``plots/operator/q_rad/<joint>`` (exo joint states);
  ``plots/passivity/<port>/{energy_j,damping}``; ``plots/rendering/error_nm/<port>``;
  ``plots/timing/{rate_hz,latency_ms}/<topic>`` (receive rate over the decimation
  interval; receive time minus header stamp); ``plots/status/<node>/<field>``.
- ``episodes`` (text log of events), ``episodes/stable_grasps``, ``plots/episode/active``
  (episode index + 1 while one is open, else 0).
"""

from __future__ import annotations

import json
import logging
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hardware import svh, uhex
from teleop.bus import codec
from teleop.bus import topics as T

log = logging.getLogger(__name__)

TIMELINE = "session_time"
DISPLAY_RATE_HZ = 30.0
FINGERS = {
    "thumb": ("Thumb_Flexion", "Thumb_Opposition"),
    "index": ("Index_Finger_Distal", "Index_Finger_Proximal"),
    "middle": ("Middle_Finger_Distal", "Middle_Finger_Proximal"),
    "ring": ("Ring_Finger",), "pinky": ("Pinky",), "spread": ("Finger_Spread",),
}
_FINGER_OF = {ch: f for f, chs in FINGERS.items() for ch in chs}
TIMED_TOPICS = (T.HAND_CHANNEL_STATES, T.HAND_COMMANDS, T.EXO_JOINT_STATES, T.EXO_MOTOR_COMMANDS)
#: the topics the view draws (a live view subscribes to these)
VIEW_TOPICS = (T.HAND_JOINT_STATES, T.HAND_CHANNEL_STATES, T.HAND_COMMANDS, T.EXO_JOINT_STATES, T.EXO_MOTOR_STATES,
               T.EXO_MOTOR_COMMANDS, T.PASSIVITY, T.RENDERING, T.FEEDBACK, T.STATUS, T.EVENTS, T.OBJECT_POSE,
               T.WRIST_POSE)
_UNDECIMATED = (T.STATUS, T.EVENTS)


def short(name: str) -> str:
    for prefix in ("Right_Hand_", "Left_Hand_", "UHEx_"):
        if name.startswith(prefix):
            return name[len(prefix):]
    return name


def numeric_leaves(obj, prefix: str = ""):
    """``(path, number)`` for every numeric leaf of nested dicts (lists and bools skipped)."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from numeric_leaves(value, f"{prefix}/{key}" if prefix else str(key))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield prefix, float(obj)


def object_shape(rr, params: dict):
    """A stand-in shape of the object in its frame (origin at its bottom centre, z up) from its
    metadata: a sphere (``radius_m``), a glass (``height_m``, diameters), else None."""
    try:
        if "radius_m" in params:
            r = float(params["radius_m"])
            return rr.Ellipsoids3D(half_sizes=[[r, r, r]], centers=[[0, 0, r]], fill_mode="solid")
        if "height_m" in params:
            h = float(params["height_m"])
            d = [float(params.get(k, 0.07)) for k in ("top_diameter_m", "bottom_diameter_m")]
            return rr.Cylinders3D(lengths=[h], radii=[sum(d) / 4], centers=[[0, 0, h / 2]])
    except (TypeError, ValueError):
        log.warning("object metadata %s has non-numeric sizes: no object shape drawn", params)
    return None


def blueprint():
    """The layout: the 3D scene large on the left; on the right, tabs of plots grouped by
    meaning (fingers, contact currents, torques, passivity per port, timing, status, episodes)."""
    import rerun.blueprint as rrb

    plots = rrb.Tabs(
        rrb.Grid(*[rrb.TimeSeriesView(origin=f"plots/fingers/{f}", name=f"{f}: commanded vs measured [rad]")
                   for f in FINGERS], name="fingers"),
        rrb.TimeSeriesView(origin="plots/contact_currents", name="contact currents [A]"),
        rrb.Vertical(rrb.TimeSeriesView(origin="plots/torques/reflected", name="reflected torques [N m]"),
                     rrb.TimeSeriesView(origin="plots/torques/actuator", name="actuator torques [N m]"),
                     name="torques"),
        rrb.Grid(*[rrb.TimeSeriesView(origin=f"plots/passivity/{short(p)}", name=f"passivity {short(p)}")
                   for p in uhex.ACTUATOR_FULL_NAMES], name="passivity"),
        rrb.Vertical(rrb.TimeSeriesView(origin="plots/timing/rate_hz", name="loop rates [Hz]"),
                     rrb.TimeSeriesView(origin="plots/timing/latency_ms", name="latency [ms]"), name="timing"),
        rrb.TimeSeriesView(origin="plots/status", name="status"),
        active_tab=0,
    )
    right = rrb.Vertical(plots, rrb.Horizontal(
        rrb.TextLogView(origin="episodes", name="episodes and stable grasps"),
        rrb.TimeSeriesView(origin="plots/episode", name="episode")), row_shares=[3, 1])
    scene = rrb.Spatial3DView(origin="/", name="scene", contents=["+ /world/**", "+ /hand/**", "+ /operator/**"])
    return rrb.Blueprint(rrb.Horizontal(scene, right, column_shares=[3, 2]), collapse_panels=True)


class View:
    """Decides what is drawn (module docstring) and sends it to the Rerun ``stream``.
    ``urdf``: the SVH URDF text (None: no hand model); ``object_params``: the object metadata."""

    def __init__(self, stream, *, start_ns: int, urdf: bytes | None = None, object_params: dict | None = None,
                 rate_hz: float | None = None, chunk_rows: int = 400_000, entity_rows: int = 8192,
                 operator=None) -> None:
        import rerun as rr

        self.rr, self.stream, self.start_ns = rr, stream, int(start_ns)
        self.min_dt_ns = int(1e9 / rate_hz) if rate_hz else 0
        self.chunk_rows, self.entity_rows = chunk_rows, entity_rows
        self.entities: set[str] = set()
        self._scalars: dict[str, tuple[list, list]] = {}
        self._joints: dict[str, tuple[list, list]] = {}
        self._poses: dict[str, tuple[list, list, list]] = {}
        self._rows = 0
        self._last_shown: dict[str, int] = {}
        self._since: dict[str, int] = {}
        self._episode: int | None = None
        self._object_shape = object_shape(rr, object_params or {})
        self._tree = self._log_urdf(urdf) if urdf is not None else None
        self.operator = operator  # an ``OperatorHand`` (recordings.operator_view) or None
        stream.send_blueprint(blueprint())

    # -- static parts ---------------------------------------------------------------------
    def _log_urdf(self, urdf: bytes):
        from rerun.urdf import UrdfTree

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "hand.urdf"
            path.write_bytes(urdf)
            tree = UrdfTree.from_file_path(path, entity_path_prefix="hand")
            tree.log_urdf_to_recording(self.stream)
        self.entities.add("hand")
        return tree

    def _mount_hand(self) -> None:
        """Hang the URDF root under ``world/wrist``: T_wrist_root = inverse(T_root_flange)."""
        rr, tree = self.rr, self._tree
        root = tree.root_link().name
        t, q = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        for joint in tree.joints():
            if joint.parent_link == root and joint.child_link.endswith("_flange") and joint.joint_type == "fixed":
                t, q = np.array(joint.origin_xyz, dtype=float), Rotation.from_euler("xyz", joint.origin_rpy).as_quat()
                break
        r_inv = Rotation.from_quat(q).inv()
        self.stream.log("hand/mount", rr.Transform3D(translation=-r_inv.apply(t), quaternion=r_inv.as_quat(),
                                                     parent_frame="tf#/world/wrist", child_frame=root), static=True)

    # -- feeding --------------------------------------------------------------------------
    def wants(self, topic: str, log_time_ns: int) -> bool:
        """Decimation: True when ``topic`` is due (counts every offered message for the rates)."""
        self._since[topic] = self._since.get(topic, 0) + 1
        if topic in _UNDECIMATED or not self.min_dt_ns:
            return True
        return log_time_ns - self._last_shown.get(topic, -(1 << 62)) >= self.min_dt_ns

    def feed(self, topic: str, log_time_ns: int, msg) -> None:
        """Draw one decoded message (call ``wants`` first when decimating)."""
        t_s = (log_time_ns - self.start_ns) * 1e-9
        last = self._last_shown.get(topic)
        count, self._since[topic] = self._since.get(topic, 1), 0
        self._last_shown[topic] = log_time_ns
        if topic in (T.OBJECT_POSE, T.WRIST_POSE):
            self._pose(topic, t_s, msg)
        elif topic == T.STATUS:
            self._status(t_s, msg)
        elif topic == T.EVENTS:
            self._event(t_s, msg)
        elif topic in T.TOPICS and T.TOPICS[topic].msg_type == codec.JOINT_STATE:
            self._joint_state(topic, t_s, msg)
            if topic in TIMED_TOPICS:
                name = topic.removeprefix("exograsp/").replace("/", "_")
                if last is not None and log_time_ns > last:
                    self._scalar(f"plots/timing/rate_hz/{name}", t_s, count * 1e9 / (log_time_ns - last))
                stamp_ns = codec.stamp_seconds(msg.header) * 1e9
                self._scalar(f"plots/timing/latency_ms/{name}", t_s, (log_time_ns - stamp_ns) * 1e-6)
        if self._rows >= self.chunk_rows:
            self.flush()

    def _scalar(self, entity: str, t_s: float, value: float) -> None:
        if np.isfinite(value):
            t, v = self._scalars.setdefault(entity, ([], []))
            t.append(t_s)
            v.append(value)
            self._rows += 1
            if len(t) >= self.entity_rows:
                self._send(entity, t, self.rr.Scalars.columns(scalars=np.asarray(v)))
                self._rows -= len(t)
                del self._scalars[entity]

    def _series(self, base: str, t_s: float, names, values) -> None:
        for name, value in zip(names, values):
            self._scalar(f"{base}/{short(name)}", t_s, float(value))

    def _joint_state(self, topic: str, t_s: float, msg) -> None:
        names, pos, eff = tuple(msg.name), np.asarray(msg.position), np.asarray(msg.effort)
        if topic == T.HAND_COMMANDS and not names:
            names = svh.CHANNEL_FULL_NAMES
        if topic == T.HAND_JOINT_STATES and self._tree is not None and len(pos) == len(names):
            for name, q in zip(names, pos):
                t, v = self._joints.setdefault(name, ([], []))
                t.append(t_s)
                v.append(float(q))
            self._rows += len(names)
        elif topic in (T.HAND_CHANNEL_STATES, T.HAND_COMMANDS) and len(pos) == len(names):
            kind = "measured" if topic == T.HAND_CHANNEL_STATES else "commanded"
            for name, q in zip(names, pos):
                ch = short(name)
                if ch in _FINGER_OF:
                    self._scalar(f"plots/fingers/{_FINGER_OF[ch]}/{kind}/{ch}", t_s, float(q))
            if topic == T.HAND_CHANNEL_STATES and len(eff) == len(names):
                self._series("plots/contact_currents", t_s, names, eff)
        elif topic == T.FEEDBACK and len(eff) == len(names):
            self._series("plots/torques/reflected", t_s, names, eff)
        elif topic == T.EXO_MOTOR_STATES and len(eff) == len(names):
            self._series("plots/torques/actuator", t_s, names, eff)
            if self.operator is not None:
                self.operator.torques(t_s, names, eff)
        elif topic == T.PASSIVITY:
            for name, e, d in zip(names, pos, eff):
                self._scalar(f"plots/passivity/{short(name)}/energy_j", t_s, float(e))
                self._scalar(f"plots/passivity/{short(name)}/damping", t_s, float(d))
        elif topic == T.RENDERING and len(pos) == len(names):
            self._series("plots/rendering/error_nm", t_s, names, pos)
        elif topic == T.EXO_JOINT_STATES and len(pos) == len(names):
            self._series("plots/operator/q_rad", t_s, names, pos)
            if self.operator is not None:
                self.operator.joints(t_s, names, pos)
                self._rows += len(names)  # the operator's buffered joint rows count towards chunk_rows

    def _pose(self, topic: str, t_s: float, msg) -> None:
        entity = "world/object" if topic == T.OBJECT_POSE else "world/wrist"
        if entity not in self.entities:
            self.entities.add(entity)
            self.stream.log(f"{entity}/axes", self.rr.TransformAxes3D(0.05), static=True)
            if entity == "world/object" and self._object_shape is not None:
                self.stream.log("world/object/shape", self._object_shape, static=True)
            if entity == "world/wrist" and self._tree is not None:
                self._mount_hand()
        p, q_wxyz, _ = codec.pose_arrays(msg)
        t, pos, quat = self._poses.setdefault(entity, ([], [], []))
        t.append(t_s)
        pos.append(p)
        quat.append([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])
        self._rows += 1

    def _status(self, t_s: float, msg) -> None:
        try:
            status = json.loads(msg.data)
        except ValueError:
            status = None
        if not isinstance(status, dict):
            log.warning("a %s message is not a JSON object: not drawn", T.STATUS)
            return
        node = str(status.get("node", "teleop"))
        for path, value in numeric_leaves(status):
            if path not in ("stamp_s", "cycles"):
                self._scalar(f"plots/status/{node}/{path}", t_s, value)

    def _event(self, t_s: float, msg) -> None:
        try:
            event = json.loads(msg.data)
            if not isinstance(event, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            event = {"kind": "invalid", "error": str(exc)}
        rr, kind = self.rr, event.get("kind")
        self.stream.set_time(TIMELINE, duration=t_s)
        text = ", ".join(f"{k}={v}" for k, v in event.items() if k != "kind")
        self.stream.log("episodes", rr.TextLog(f"{kind}: {text}", level="INFO"))
        self.entities.add("episodes")
        if kind == "episode_start":
            self._episode = int(event.get("episode", 0) or 0)
            self._scalar("plots/episode/active", t_s, self._episode + 1.0)
        elif kind in ("episode_stop", "discard", "redo"):
            self._scalar("plots/episode/active", t_s, 0.0)
            self._episode = None
        elif kind == "stable_grasp":
            self.stream.log("episodes/stable_grasps", rr.TextLog(f"stable grasp: episode {self._episode}"))
            self.entities.add("episodes/stable_grasps")

    # -- sending --------------------------------------------------------------------------
    def _send(self, entity: str, t_s: list, columns) -> None:
        self.rr.send_columns(entity, indexes=[self.rr.TimeColumn(TIMELINE, duration=np.asarray(t_s))],
                             columns=columns, recording=self.stream)
        self.entities.add(entity)

    def flush(self) -> None:
        """Send every buffered row as one chunk per entity, then empty the buffers."""
        rr = self.rr
        for entity, (t, v) in self._scalars.items():
            if t:
                self._send(entity, t, rr.Scalars.columns(scalars=np.asarray(v)))
        for name, (t, v) in self._joints.items():
            joint = self._tree.get_joint_by_name(name)
            if joint is None:
                continue
            self._send(f"hand/joint_transforms/{name}", t, joint.compute_transform_columns(v, clamp=False))
        for entity, (t, pos, quat) in self._poses.items():
            if t:
                self._send(entity, t, rr.Transform3D.columns(translation=np.asarray(pos), quaternion=np.asarray(quat)))
        if self.operator is not None:
            self.operator.flush(self._send)
        self._scalars, self._joints, self._poses, self._rows = {}, {}, {}, 0
        self.stream.flush()  # wait until the sink took the chunks: the SDK's buffers stay bounded too
