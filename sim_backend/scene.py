"""The grasp scene: a table, the SVH on a commandable 6-DoF wrist, one object.

The hand's root body has a free joint welded to a mocap body ``wrist_target``: setting the
mocap pose moves the wrist (approach, close, lift) while contacts stay physical, because
the weld is a stiff but soft constraint, not a teleport. World frame: z up, table top at
``table_top_z_m``. The object (``SimObject``: anything with ``mjcf_assets()`` and
``mjcf_body(pos_m, body_name)``) rests on the table at ``object_xy_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hardware.config import dataclass_kwargs, read_toml_table
from sim_backend import svh_model
from sim_backend.errors import SimError
from sim_backend.svh_model import _f, _indent

OBJECT_BODY = "object"
WRIST_MOCAP = "wrist_target"
HAND_ROOT = f"{svh_model.P}base_link"


def palm_down_quat_wxyz() -> tuple[float, float, float, float]:
    """Wrist orientation with the palm facing down (hand y → world -z) and the fingers
    along world +x (hand z → world +x): rotation matrix ``[[0,0,1],[-1,0,0],[0,-1,0]]``."""
    return (0.5, -0.5, 0.5, -0.5)


@dataclass(frozen=True)
class SceneConfig:
    """Scene layout and the wrist weld's impedance (MuJoCo solref/solimp)."""

    table_top_z_m: float = 0.4
    table_half_size_m: tuple[float, float] = (0.35, 0.35)
    table_friction: float = 0.8
    object_xy_m: tuple[float, float] = (0.0, 0.0)
    wrist_pos_m: tuple[float, float, float] = (-0.12, 0.01, 0.62)
    wrist_quat_wxyz: tuple[float, float, float, float] = palm_down_quat_wxyz()
    weld_solref: tuple[float, float] = (0.004, 1.0)
    weld_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)

    def __post_init__(self) -> None:
        q = np.asarray(self.wrist_quat_wxyz, float)
        if q.shape != (4,) or not np.isclose(np.linalg.norm(q), 1.0, atol=1e-6):
            raise SimError(f"SceneConfig.wrist_quat_wxyz must be a unit quaternion (w, x, y, z), got {q}")

    @classmethod
    def from_dict(cls, values: dict) -> "SceneConfig":
        return cls(**dataclass_kwargs(cls, values, error=SimError))

    @classmethod
    def from_toml(cls, path: str | Path) -> "SceneConfig":
        return cls.from_dict(read_toml_table(path, what="scene config", error=SimError))


def build_scene_xml(obj=None, config: SceneConfig | None = None, timestep_s: float = 0.001) -> str:
    """MJCF text of the scene: table, the hand (free root welded to the mocap wrist), ``obj``.

    ``obj`` is a ``SimObject`` (or ``None`` for the empty scene); its body is named
    ``"object"`` and rests on the table at ``config.object_xy_m``. ``timestep_s``: physics step."""
    c = config or SceneConfig()
    if not 0.0 < timestep_s <= 0.005:
        raise SimError(f"physics timestep must be in (0, 0.005] s, got {timestep_s}")
    hz = 0.02
    obj_assets = obj.mjcf_assets() if obj is not None else ""
    obj_body = ""
    if obj is not None:
        obj_body = obj.mjcf_body(pos_m=(c.object_xy_m[0], c.object_xy_m[1], c.table_top_z_m), body_name=OBJECT_BODY)
    hand = svh_model.mjcf_body(pos_m=c.wrist_pos_m, quat_wxyz=c.wrist_quat_wxyz, free=True)
    return f"""<mujoco model="svh grasp scene">
  <compiler angle="radian" autolimits="true"/>
  {svh_model.mjcf_option(timestep_s)}
  <statistic center="0 0 {_f(c.table_top_z_m + 0.1)}" extent="0.5"/>
  <visual><headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/></visual>
  <default>
{_indent(svh_model.mjcf_default())}
  </default>
  <asset>
{_indent(obj_assets)}
  </asset>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" rgba="0.2 0.3 0.4 1"/>
    <geom name="table" type="box" pos="0 0 {_f(c.table_top_z_m - hz)}" size="{_f(*c.table_half_size_m, hz)}"
          friction="{_f(c.table_friction)} 0.005 0.0001" rgba="0.55 0.45 0.35 1"/>
    <body name="{WRIST_MOCAP}" mocap="true" pos="{_f(c.wrist_pos_m)}" quat="{_f(c.wrist_quat_wxyz)}">
      <site name="wrist_target" size="0.01" rgba="0 1 0 0.5" group="4"/>
    </body>
{_indent(hand)}
{_indent(obj_body)}
  </worldbody>
  <contact>
{_indent(svh_model.mjcf_contact())}
  </contact>
  <equality>
    <weld name="wrist" body1="{WRIST_MOCAP}" body2="{HAND_ROOT}" relpose="0 0 0 1 0 0 0"
          solref="{_f(c.weld_solref)}" solimp="{_f(c.weld_solimp)}"/>
{_indent(svh_model.mjcf_equality())}
  </equality>
  <actuator>
{_indent(svh_model.mjcf_actuator())}
  </actuator>
</mujoco>
"""


def load_scene(obj=None, config: SceneConfig | None = None, timestep_s: float = 0.001):
    """Compile the scene: ``(mujoco.MjModel, mujoco.MjData)``."""
    import mujoco

    xml = build_scene_xml(obj, config, timestep_s)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise SimError(f"the grasp scene does not compile: {exc}") from exc
    return model, mujoco.MjData(model)
