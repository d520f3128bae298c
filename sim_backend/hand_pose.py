"""The SVH model posed at channel positions, without physics: fingertips and pictures.

``HandPose`` loads the hand alone (``models/svh/svh.xml``, base at the origin, hand frame:
x across the fingers, y out of the palm, z along the fingers), sets the 20 joints from the
9 channels through the couplings (``hardware.svh.joint_positions_from_channels``) and runs
MuJoCo's forward kinematics. ``render`` draws it offscreen with ``mujoco.Renderer``; that
needs an OpenGL context: set ``MUJOCO_GL=egl`` (or ``osmesa``) on a machine without a
display before mujoco is imported (``offscreen_gl`` does it).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from hardware import svh
from sim_backend.errors import SimError
from sim_backend.svh_model import mjcf_path

#: Fingers of the SVH model's tip sites (``Right_Hand_<finger>_tip``).
TIP_FINGERS = ("thumb", "index", "middle", "ring", "pinky")


_PROBE = "import mujoco; r = mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8); r.close()"


def offscreen_gl() -> str:
    """Choose MuJoCo's OpenGL backend for offscreen rendering, before ``import mujoco``:
    the user's ``MUJOCO_GL`` if set (or mujoco already imported), else the first of
    ``egl``, ``osmesa`` that renders in a probe process; returns it ("" if none works)."""
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules:
        return os.environ.get("MUJOCO_GL", "glfw")
    for backend in ("egl", "osmesa"):
        env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
        if subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60, check=False).returncode == 0:
            os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
            return backend
    return ""


class HandPose:
    """The hand model posed by channel positions (9,) [rad] (``svh.CHANNEL_NAMES`` order)."""

    def __init__(self) -> None:
        import mujoco

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(mjcf_path()))
        self.data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(n).qposadr[0] for n in svh.JOINT_FULL_NAMES])
        head = self.model.vis.headlight  # the model has no light of its own
        head.ambient[:], head.diffuse[:], head.specular[:] = (0.35,) * 3, (0.75,) * 3, (0.1,) * 3

    def set(self, q_channels_rad) -> HandPose:
        """Pose the hand (joints from the channels through the couplings) and run the kinematics."""
        q = np.asarray(q_channels_rad, dtype=float).reshape(-1)
        if q.shape != (svh.N_CHANNELS,) or not np.all(np.isfinite(q)):
            raise SimError(f"HandPose.set: expected {svh.N_CHANNELS} finite channel positions "
                           f"({', '.join(svh.CHANNEL_NAMES)}), got {q_channels_rad!r}")
        self.data.qpos[:] = 0.0
        self.data.qpos[self._qadr] = svh.joint_positions_from_channels(q)
        self._mj.mj_kinematics(self.model, self.data)
        return self

    def tip_m(self, finger: str) -> np.ndarray:
        """Fingertip position (3,) [m] in the hand frame at the last ``set``."""
        if finger not in TIP_FINGERS:
            raise SimError(f"unknown finger {finger!r}; valid: {', '.join(TIP_FINGERS)}")
        return self.data.site(f"{svh.PREFIX}{finger}_tip").xpos.copy()

    def render(self, width: int = 480, height: int = 480, azimuth_deg: float = 200.0,
               elevation_deg: float = -25.0, distance_m: float = 0.42) -> np.ndarray:
        """RGB picture (height, width, 3) uint8 of the posed hand from a free camera
        looking at the palm's centre (needs an offscreen OpenGL context, see the module)."""
        mj = self._mj
        try:
            renderer = mj.Renderer(self.model, height=height, width=width)
        except Exception as exc:  # no OpenGL context: say which backend failed and how to fix it
            raise SimError(f"offscreen rendering with MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')} failed: "
                           f"{exc}; install libegl1 (egl) or libosmesa6 (osmesa) and set MUJOCO_GL") from exc
        cam = mj.MjvCamera()
        cam.lookat[:] = (0.0, 0.0, 0.09)
        cam.azimuth, cam.elevation, cam.distance = azimuth_deg, elevation_deg, distance_m
        try:
            renderer.update_scene(self.data, camera=cam)
            return renderer.render().copy()
        finally:
            renderer.close()
