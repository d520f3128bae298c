"""Replay a recording in Rerun: the hand animated by its recorded joints, plus plots.

Timeline ``session_time``: seconds from the recording's first message (receive clock).
Entities:

- ``hand/...``: the SVH model from the recording's ``hand.urdf`` attachment (static
  geometry), animated by one ``Transform3D`` per joint and message
  (``hand/joint_transforms/<joint>``, from ``UrdfJoint.compute_transform_columns``).
- ``world/object``, ``world/wrist``: the simulated object and wrist poses (with a stand-in
  sphere or cylinder from the ``object`` metadata at ``world/object/shape``); the hand's
  root link hangs under ``world/wrist`` (``hand/mount``), so hand and object share the world.
- ``plots/hand/q_rad|tau_nm/<joint>``, ``plots/hand/current_a/<channel>``,
  ``plots/operator/q_rad/<joint>``, ``plots/exo/tau_nm/<actuator>``,
  ``plots/passivity/energy_j|damping/<port>``, ``plots/rendering/error_nm/<port>``,
  ``plots/timing/period_ms|latency_ms/<topic>`` (receive period; receive minus header stamp),
  ``plots/status/<node>/<field>``: the numbers of the teleop node's JSON status (loop rate,
  overruns, compute time, command latency percentiles, watchdog ages).
- ``episodes``: a text log of every session event; ``plots/episode/active`` is the episode
  index + 1 while one is open, else 0.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path
from urllib.parse import quote

import numpy as np

from recordings.errors import RecordingError
from recordings.mcap_writer import URDF_ATTACHMENT, ensure_new_output
from recordings.reader import Recording
from scipy.spatial.transform import Rotation
from teleop.bus import topics as T
import json
from recordings.episodes import load_episodes

log = logging.getLogger(__name__)

TIMELINE = "session_time"
WEB_PORT = 9090


def _short(name: str) -> str:
    for prefix in ("Right_Hand_", "Left_Hand_", "UHEx_"):
        if name.startswith(prefix):
            return name[len(prefix):]
    return name


def _send_scalars(rr, stream, entity: str, t_s: np.ndarray, values: np.ndarray) -> None:
    ok = np.isfinite(values)
    if ok.any():
        rr.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t_s[ok])],
                        columns=rr.Scalars.columns(scalars=values[ok]), recording=stream)


def _attach_to_wrist(rr, stream, tree) -> None:
    """Hang the URDF's root link under the recorded wrist (flange) pose ``world/wrist``:
    T_wrist_root = inverse(T_root_flange) when the root has a fixed ``*_flange`` child,
    else identity. Frame ids follow Rerun's implicit ``tf#/<entity path>`` frames."""
    root = tree.root_link().name
    t_root_flange, q_xyzw = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
    for joint in tree.joints():
        if joint.parent_link == root and joint.child_link.endswith("_flange") and joint.joint_type == "fixed":
            t_root_flange = np.array(joint.origin_xyz, dtype=float)
            q_xyzw = Rotation.from_euler("xyz", joint.origin_rpy).as_quat()
            break
    r_inv = Rotation.from_quat(q_xyzw).inv()
    stream.log("hand/mount", rr.Transform3D(translation=-r_inv.apply(t_root_flange), quaternion=r_inv.as_quat(),
                                            parent_frame="tf#/world/wrist", child_frame=root), static=True)


def _log_hand_model(rr, stream, rec: Recording, series, at_wrist: bool) -> list[str]:
    """Log the URDF and its joint transforms; returns the joints animated."""
    from rerun.urdf import UrdfTree

    urdf = rec.attachments().get(URDF_ATTACHMENT)
    if urdf is None:
        log.warning("%s has no %s attachment: replay without the hand model", rec.path, URDF_ATTACHMENT)
        return []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / URDF_ATTACHMENT
        path.write_bytes(urdf)
        try:
            tree = UrdfTree.from_file_path(path, entity_path_prefix="hand")
            tree.log_urdf_to_recording(stream)
        except Exception as exc:
            raise RecordingError(f"{rec.path}: the {URDF_ATTACHMENT} attachment is not a usable URDF: {exc}") from exc
    if at_wrist:
        _attach_to_wrist(rr, stream, tree)
    if series is None:
        return []
    t_s = (series.log_time_ns - rec.start_ns) * 1e-9
    animated = []
    for j, name in enumerate(series.names):
        joint = tree.get_joint_by_name(name)
        if joint is None:
            log.warning("joint %s of the recording is not in the URDF: not animated", name)
            continue
        cols = joint.compute_transform_columns(series.position[:, j].tolist(), clamp=False)
        rr.send_columns(f"hand/joint_transforms/{name}", indexes=[rr.TimeColumn(TIMELINE, duration=t_s)],
                        columns=cols, recording=stream)
        animated.append(name)
    return animated


def _log_pose(rr, stream, rec: Recording, topic: str, entity: str) -> bool:
    t_ns, pos, quat = rec.pose_series(topic)
    if not len(t_ns):
        return False
    t_s = (t_ns - rec.start_ns) * 1e-9
    xyzw = np.column_stack([quat[:, 1:], quat[:, :1]])
    rr.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t_s)],
                    columns=rr.Transform3D.columns(translation=pos, quaternion=xyzw), recording=stream)
    stream.log(f"{entity}/axes", rr.TransformAxes3D(0.05), static=True)
    return True


def _object_shape(rr, params: dict):
    """A stand-in shape of the recorded object in its frame (origin at its bottom centre, z
    up) from its metadata: a sphere (``radius_m``), a glass (``height_m``, diameters), else None."""
    try:
        if "radius_m" in params:
            r = float(params["radius_m"])
            return rr.Ellipsoids3D(half_sizes=[[r, r, r]], centers=[[0, 0, r]], fill_mode="solid")
        if "height_m" in params:
            h = float(params["height_m"])
            d = [float(params.get(k, 0.07)) for k in ("top_diameter_m", "bottom_diameter_m")]
            return rr.Cylinders3D(lengths=[h], radii=[sum(d) / 4], centers=[[0, 0, h / 2]])
    except (TypeError, ValueError):
        log.warning("object metadata %s has non-numeric sizes: no object shape in the replay", params)
    return None


def log_recording(rec: Recording, stream, progress: bool = False) -> dict:
    """Log everything of ``rec`` to the Rerun ``stream``; returns a summary of what was logged."""
    import rerun as rr

    plots = {
        T.HAND_JOINT_STATES: [("position", "plots/hand/q_rad"), ("effort", "plots/hand/tau_nm")],
        T.HAND_CHANNEL_STATES: [("effort", "plots/hand/current_a")],
        T.EXO_JOINT_STATES: [("position", "plots/operator/q_rad")],
        T.EXO_MOTOR_STATES: [("effort", "plots/exo/tau_nm")],
        T.PASSIVITY: [("position", "plots/passivity/energy_j"), ("effort", "plots/passivity/damping")],
        T.RENDERING: [("position", "plots/rendering/error_nm")],
    }
    timing = [T.HAND_CHANNEL_STATES, T.HAND_COMMANDS, T.EXO_JOINT_STATES, T.EXO_MOTOR_COMMANDS]
    series = rec.joint_state_series(sorted(set(plots) | set(timing)), progress="replay" if progress else None)
    at_wrist = T.WRIST_POSE in rec.channels
    summary = {"joints_animated": _log_hand_model(rr, stream, rec, series.get(T.HAND_JOINT_STATES), at_wrist),
               "plots": []}
    for topic, fields in plots.items():
        s = series.get(topic)
        if s is None:
            continue
        t_s = (s.log_time_ns - rec.start_ns) * 1e-9
        for field, base in fields:
            values = getattr(s, field)
            for j, name in enumerate(s.names):
                _send_scalars(rr, stream, f"{base}/{_short(name)}", t_s, values[:, j])
            summary["plots"].append(base)
    for topic in timing:
        s = series.get(topic)
        if s is None or len(s.log_time_ns) < 2:
            continue
        short = topic.removeprefix("exograsp/").replace("/", "_")
        t_s = (s.log_time_ns - rec.start_ns) * 1e-9
        _send_scalars(rr, stream, f"plots/timing/period_ms/{short}", t_s[1:], np.diff(s.log_time_ns) * 1e-6)
        latency_ms = (s.log_time_ns - np.round(s.stamp_s * 1e9).astype(np.int64)) * 1e-6
        _send_scalars(rr, stream, f"plots/timing/latency_ms/{short}", t_s, latency_ms)
        summary["plots"].append(f"plots/timing/{short}")
    summary["status"] = _log_status(rr, stream, rec, T.STATUS)
    summary["object"] = _log_pose(rr, stream, rec, T.OBJECT_POSE, "world/object")
    shape = _object_shape(rr, rec.metadata_values("object"))
    if summary["object"] and shape is not None:
        stream.log("world/object/shape", shape, static=True)
    summary["wrist"] = _log_pose(rr, stream, rec, T.WRIST_POSE, "world/wrist")
    summary["episodes"] = _log_episodes(rr, stream, rec)
    return summary


def _numeric_leaves(obj, prefix: str = ""):
    """``(path, number)`` for every numeric leaf of nested dicts (lists and bools skipped)."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from _numeric_leaves(value, f"{prefix}/{key}" if prefix else str(key))
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield prefix, float(obj)


def _log_status(rr, stream, rec: Recording, topic: str) -> list[str]:
    """Plot the numeric fields of the JSON STATUS messages (loop rate, overruns, compute and
    latency statistics, watchdog ages) at ``plots/status/<node>/<field>``."""
    series: dict[str, tuple[list, list]] = {}
    skipped = 0
    for raw, msg in rec.messages([topic]) if topic in rec.channels else ():
        try:
            status = json.loads(msg.data)
        except ValueError:
            status = None
        if not isinstance(status, dict):
            skipped += 1
            continue
        node = str(status.get("node", "teleop"))
        for path, value in _numeric_leaves(status):
            if path not in ("stamp_s", "cycles"):
                t, v = series.setdefault(f"plots/status/{node}/{path}", ([], []))
                t.append((raw.log_time_ns - rec.start_ns) * 1e-9)
                v.append(value)
    if skipped:
        log.warning("%s: %d %s messages are not JSON objects: not plotted", rec.path, skipped, topic)
    for entity, (t, v) in series.items():
        _send_scalars(rr, stream, entity, np.array(t), np.array(v))
    return sorted(series)


def _log_episodes(rr, stream, rec: Recording) -> int:
    events = rec.events()
    for event in events:
        stream.set_time(TIMELINE, duration=(event["log_time_ns"] - rec.start_ns) * 1e-9)
        text = ", ".join(f"{k}={v}" for k, v in event.items() if k not in ("kind", "log_time_ns"))
        stream.log("episodes", rr.TextLog(f"{event.get('kind')}: {text}", level="INFO"))
    episodes = load_episodes(rec, events)
    t, v = [], []
    for ep in episodes:
        stop = ep.stop_ns if ep.stop_ns is not None else rec.end_ns
        t += [ep.start_ns, stop]
        v += [ep.index + 1.0, 0.0]
        for mark in ep.stable_ns:
            stream.set_time(TIMELINE, duration=(mark - rec.start_ns) * 1e-9)
            stream.log("episodes/stable_grasps", rr.TextLog(f"stable grasp: episode {ep.index} ({ep.label})"))
    if t:
        _send_scalars(rr, stream, "plots/episode/active", (np.array(t) - rec.start_ns) * 1e-9, np.array(v))
    return len(episodes)


def check_display(environ=None) -> None:
    """``RecordingError`` when a spawned viewer could not open a window: on Linux without
    ``DISPLAY`` or ``WAYLAND_DISPLAY`` it would wait forever for a viewer that never starts."""
    env = os.environ if environ is None else environ
    if sys.platform.startswith("linux") and not (env.get("DISPLAY") or env.get("WAYLAND_DISPLAY")):
        raise RecordingError("no display (neither DISPLAY nor WAYLAND_DISPLAY is set) to open the Rerun viewer: "
                             "use --save OUT.rrd to write a file, or --serve to view it in a browser")


def replay(path: str | Path, save: str | Path | None = None, serve: bool = False, *, force: bool = False,
           progress: bool = False) -> dict:
    """Replay ``path``: into ``save`` (.rrd), else served to a browser (``serve``: the
    summary's ``viewer_url``; the server lives as long as this process), else a spawned
    viewer. Returns the summary of ``log_recording``."""
    import rerun as rr

    if save is None and not serve:
        check_display()
    if save is not None:
        ensure_new_output(Path(save), force)  # before the recording is read: a clear error, nothing written
    with Recording(path) as rec:
        stream = rr.RecordingStream("exograsp_replay", recording_id=rec.session_id)
        if save is not None:
            stream.save(ensure_new_output(Path(save), force))
        elif serve:
            grpc_url = stream.serve_grpc()
            rr.serve_web_viewer(web_port=WEB_PORT, connect_to=grpc_url, open_browser=False)
            viewer_url = f"http://127.0.0.1:{WEB_PORT}/?url={quote(grpc_url, safe='')}"
        else:
            stream.spawn()
        summary = log_recording(rec, stream, progress)
        if serve and save is None:
            summary["viewer_url"] = viewer_url
        stream.flush()
        if save is not None:
            stream.disconnect()
    return summary
