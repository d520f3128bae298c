"""The operator's hand and the U-HEx linkage in the Rerun view, from the U-HEx finger dimensions.

``operator_urdf(config)`` writes a URDF of the operator's fingers: a palm (x distal, y
towards the thumb, z dorsal) with one chain per finger whose joints are the 14
``uhex.JOINT_FULL_NAMES`` (flexion about the finger plane's -z, abduction about its dorsal
y, as in ``hardware.uhex_kinematics``) and whose phalanges have the configured
``proximal_length_m``/``middle_length_m`` (so a changed ``UHexConfig`` changes the drawing).
``OperatorHand`` animates it from ``exo/joint_states`` (``operator/joint_transforms/<joint>``)
and draws each finger's closed linkage (A-B crank, coupler D1-B-D2, links D1-C1, D2-C2, from
``FingerLinkage.solve``) at ``operator/linkage/<finger>`` in the finger-plane frame, plus the
actuator torque from ``exo/motor_states`` as an arrow at the actuator pivot A (0.1 m per N m,
along the plane normal) labelled with its value. The palm hangs ``OFFSET_M`` beside the world.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from hardware import uhex
from hardware.uhex_kinematics import UHexConfig, UHexKinematics

OFFSET_M = (0.0, -0.3, 0.0)
ARROW_M_PER_NM = 0.1
#: MCP (thumb: CMC) position on the palm [m] and yaw of the finger plane [rad]
MOUNTS = {"Thumb": ((0.015, 0.03, 0.0), 0.9), "Index": ((0.09, 0.025, 0.0), 0.0),
          "Middle": ((0.095, 0.0, 0.0), 0.0), "Ring": ((0.09, -0.022, 0.0), 0.0), "Little": ((0.08, -0.042, 0.0), 0.0)}
THUMB_METACARPAL_M = 0.045
RADIUS_M = 0.008


def _segments(finger: str, cfg) -> list[tuple[str, float]]:
    """(joint, x offset of its origin from the previous joint [m]) along the finger's chain."""
    p = cfg.proximal_length_m
    if finger == "Thumb":
        return [("CMC_Flexion", 0.0), ("CMC_Abduction", 0.0), ("MCP_Flexion", THUMB_METACARPAL_M),
                ("MCP_Abduction", 0.0), ("IP_Flexion", p)]
    joints = uhex.FINGER_JOINTS[finger]
    return [(j, p if j == "PIP_Flexion" else 0.0) for j in joints]


def link_name(finger: str, joint: str | None = None) -> str:
    return f"op_{finger}_{joint}" if joint else f"op_{finger}_base"


def plane_link(finger: str, cfg) -> str:
    """The link whose frame is the finger's linkage plane (parent of the first driven joint)."""
    chain = [j for j, _ in _segments(finger, cfg)]
    i = chain.index(cfg.driven_joints[0])
    return link_name(finger, chain[i - 1]) if i else link_name(finger)


def _cylinder(length_m: float) -> str:
    if length_m <= 0:
        return ""
    return (f'<visual><origin xyz="{length_m / 2:.5f} 0 0" rpy="0 {math.pi / 2:.6f} 0"/>'
            f'<geometry><cylinder radius="{RADIUS_M}" length="{length_m:.5f}"/></geometry></visual>')


def operator_urdf(config: UHexConfig | None = None) -> str:
    """The URDF text of the operator's hand for ``config`` (module docstring)."""
    config = config or UHexConfig()
    out = ['<?xml version="1.0"?>', '<robot name="operator_hand">',
           '<link name="op_palm"><visual><origin xyz="0.045 0 -0.012"/><geometry><box size="0.1 0.09 0.02"/>'
           '</geometry></visual></link>']
    for finger in uhex.FINGERS:
        cfg = config.fingers[finger]
        (x, y, z), yaw = MOUNTS[finger]
        out.append(f'<link name="{link_name(finger)}"/>')
        out.append(f'<joint name="op_{finger}_mount" type="fixed"><parent link="op_palm"/><child link="{link_name(finger)}"/>'
                   f'<origin xyz="{x} {y} {z}" rpy="{math.pi / 2:.6f} 0 {yaw}"/></joint>')
        chain = _segments(finger, cfg)
        parent = link_name(finger)
        lo, hi = dict(zip(uhex.JOINT_NAMES, uhex.HUMAN_LOWER_RAD)), dict(zip(uhex.JOINT_NAMES, uhex.HUMAN_UPPER_RAD))
        for k, (joint, offset) in enumerate(chain):
            after = chain[k + 1][1] if k + 1 < len(chain) else cfg.middle_length_m
            child = link_name(finger, joint)
            axis = "0 1 0" if "Abduction" in joint else "0 0 -1"
            key = f"{finger}_{joint}"
            out.append(f'<link name="{child}">{_cylinder(after)}</link>')
            out.append(f'<joint name="UHEx_{key}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                       f'<origin xyz="{offset:.5f} 0 0"/><axis xyz="{axis}"/>'
                       f'<limit lower="{lo.get(key, -math.pi):.4f}" upper="{hi.get(key, math.pi):.4f}" effort="1" '
                       f'velocity="10"/></joint>')
            parent = child
    out.append("</robot>")
    return "\n".join(out)


class OperatorHand:
    """Draws the operator's hand and linkage on ``stream`` (module docstring); ``rate_hz``
    limits the linkage solves (the joints are animated at every message given)."""

    def __init__(self, stream, config: UHexConfig | None = None, rate_hz: float = 30.0) -> None:
        import rerun as rr
        from rerun.urdf import UrdfTree

        self.rr, self.stream = rr, stream
        self.kin = UHexKinematics(config)
        self.min_dt_s = 1.0 / rate_hz if rate_hz else 0.0
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "operator.urdf"
            path.write_text(operator_urdf(self.kin.config))
            self.tree = UrdfTree.from_file_path(path, entity_path_prefix="operator")
            self.tree.log_urdf_to_recording(stream)
        stream.log("operator/mount", rr.Transform3D(translation=OFFSET_M, parent_frame="tf#/world",
                                                    child_frame="op_palm"), static=True)
        for finger in uhex.FINGERS:
            frame = rr.CoordinateFrame(plane_link(finger, self.kin.config.fingers[finger]))
            stream.log(f"operator/linkage/{finger}", frame, static=True)
            stream.log(f"operator/linkage/{finger}", rr.LineStrips3D.from_fields(radii=0.0015, colors=[[230, 160, 40]]),
                       static=True)
            stream.log(f"operator/linkage/{finger}/torque", frame, static=True)
            stream.log(f"operator/linkage/{finger}/torque", rr.Arrows3D.from_fields(colors=[[220, 50, 50]]),
                       static=True)
        self._joints: dict[str, tuple[list, list]] = {}
        #: finger -> (times, strips (4 per row)); finger -> (times, origins, vectors, labels)
        self._strips: dict[str, tuple[list, list]] = {}
        self._arrows: dict[str, tuple[list, list, list, list]] = {}
        self._pose_t = -math.inf
        self._tau_t = -math.inf
        self._q14 = None

    def joints(self, t_s: float, names, q_rad) -> None:
        for name, q in zip(names, q_rad):
            t, v = self._joints.setdefault(name, ([], []))
            t.append(t_s)
            v.append(float(q))
        q14 = dict(zip(names, q_rad))
        self._q14 = np.array([q14.get(n, 0.0) for n in uhex.JOINT_FULL_NAMES])
        if t_s - self._pose_t >= self.min_dt_s:
            self._pose_t = t_s
            self._linkage(t_s)

    def _linkage(self, t_s: float) -> None:
        for finger, fl in zip(uhex.FINGERS, self.kin.fingers):
            try:
                p = fl.solve(self._q14[self.kin.joint_slices[finger]]).points_m
            except Exception:  # an unclosable pose (a bad sample): keep the last drawing
                continue
            xyz = {k: [float(v[0]), float(v[1]), 0.0] for k, v in p.items()}
            strips = [[xyz["A"], xyz["B"]], [xyz["D1"], xyz["B"], xyz["D2"], xyz["D1"]],
                      [xyz["D1"], xyz["C1"]], [xyz["D2"], xyz["C2"]]]
            t, rows = self._strips.setdefault(finger, ([], []))
            t.append(t_s)
            rows.extend(strips)
            self._a = {**getattr(self, "_a", {}), finger: xyz["A"]}

    def torques(self, t_s: float, names, tau_nm) -> None:
        if t_s - self._tau_t < self.min_dt_s or not hasattr(self, "_a"):
            return
        self._tau_t = t_s
        tau = dict(zip(names, tau_nm))
        for finger, actuator in zip(uhex.FINGERS, uhex.ACTUATOR_FULL_NAMES):
            if finger in self._a and actuator in tau:
                value = float(tau[actuator])
                t, origins, vectors, labels = self._arrows.setdefault(finger, ([], [], [], []))
                t.append(t_s)
                origins.append(self._a[finger])
                vectors.append([0.0, 0.0, value * ARROW_M_PER_NM])
                labels.append(f"{value:+.3f} N m")

    def flush(self, send) -> None:
        """Send the buffered joint, linkage and torque rows with ``send(entity, t_s, columns)``
        (one chunk per entity: no per-row log calls)."""
        rr = self.rr
        for name, (t, v) in self._joints.items():
            joint = self.tree.get_joint_by_name(name)
            if joint is not None and t:
                send(f"operator/joint_transforms/{name}", t, joint.compute_transform_columns(v, clamp=False))
        for finger, (t, strips) in self._strips.items():
            send(f"operator/linkage/{finger}", t,
                 rr.LineStrips3D.columns(strips=strips).partition([len(strips) // len(t)] * len(t)))
        for finger, (t, origins, vectors, labels) in self._arrows.items():
            send(f"operator/linkage/{finger}/torque", t,
                 rr.Arrows3D.columns(origins=origins, vectors=vectors, labels=labels))
        self._joints, self._strips, self._arrows = {}, {}, {}
