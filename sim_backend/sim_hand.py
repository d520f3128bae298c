"""``SimHand``: the SVH in MuJoCo, behind the same ``HandDriver`` interface as the real hand.

Per channel ``c``, at every physics step (1 kHz), the SVH's position-current cascade:

    i_cmd = clip(kp_c (q_target - q) - kd_c q_dot, -i_max_c, +i_max_c)     [A]
    tau_c = k_t,c * i_cmd                                                   [N m]

``q``, ``q_dot`` are the channel's master joint angle and velocity; ``tau_c`` drives that
joint and the coupling equalities carry the mimic joints (``q_mimic = k q_master``). The
current loop is ideal (the current equals its command). Reported: channel positions [rad],
velocities [rad/s], currents [A] and ``channel_torque_nm = k_t * current``.

Time: ``advance(dt_s)`` steps the physics by ``dt_s`` as fast as the CPU goes (lockstep);
real time is the hand node's loop calling ``advance`` once per cycle on a wall clock.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hardware import svh
from hardware.clock import Clock
from hardware.config import dataclass_kwargs, read_toml_table
from hardware.driver import DriverState, HandDriver, SimulatedDevice
from hardware.errors import InvalidCommandError
from hardware.types import Applied, HandCommand, HandState, check_hand_targets, checked_vector
from sim_backend import scene as scene_mod
from sim_backend.errors import SimError
from sim_backend.objects import make_object

log = logging.getLogger(__name__)


def _t(a) -> tuple[float, ...]:
    return tuple(float(x) for x in a)


@dataclass(frozen=True)
class SimHandConfig:
    """Simulated SVH. Per-channel tuples are in ``svh.CHANNEL_NAMES`` order.

    - ``torque_constant_nm_per_a``: joint torque per motor current (gear included).
    - ``current_limit_a``: the firmware 2.3 current limits (``svh.CURRENT_LIMIT_A``).
    - ``kp_a_per_rad``: position gain: the current saturates beyond ≈ 0.06 rad of error.
    - ``kd_a_s_per_rad``: velocity gain: damping ratio ≈ 0.8 with the channel inertia
      ``Aᵀ M(0) A`` of the model (dominated by the motors' armature).
    - ``physics_dt_s``: physics and cascade step (1 kHz).
    - ``scene``: table, wrist and object placement (``SceneConfig``).
    """

    torque_constant_nm_per_a: tuple[float, ...] = _t(svh.TORQUE_CONSTANT_NM_PER_A)
    current_limit_a: tuple[float, ...] = _t(svh.CURRENT_LIMIT_A)
    kp_a_per_rad: tuple[float, ...] = _t(svh.CURRENT_LIMIT_A / 0.06)
    kd_a_s_per_rad: tuple[float, ...] = (0.29, 0.30, 0.28, 0.26, 0.28, 0.19, 0.23, 0.22, 0.35)
    physics_dt_s: float = 0.001
    scene: scene_mod.SceneConfig = field(default_factory=scene_mod.SceneConfig)

    def __post_init__(self) -> None:
        for f in ("torque_constant_nm_per_a", "current_limit_a", "kp_a_per_rad", "kd_a_s_per_rad"):
            v = np.asarray(getattr(self, f), float)
            if v.shape != (svh.N_CHANNELS,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise SimError(f"SimHandConfig.{f} needs {svh.N_CHANNELS} finite values >= 0, got {getattr(self, f)}")
        if not 0.0 < self.physics_dt_s <= 0.005:
            raise SimError(f"SimHandConfig.physics_dt_s must be in (0, 0.005] s, got {self.physics_dt_s}")

    @classmethod
    def from_dict(cls, values: dict) -> "SimHandConfig":
        kw = dataclass_kwargs(cls, values, error=SimError)
        if "scene" in kw:
            kw["scene"] = scene_mod.SceneConfig.from_dict(kw["scene"])
        return cls(**kw)

    @classmethod
    def from_toml(cls, path: str | Path) -> "SimHandConfig":
        """Load from TOML: top-level keys as the fields, a ``[scene]`` table for ``scene``."""
        return cls.from_dict(read_toml_table(path, what="SimHand config", error=SimError))


class SimHand(HandDriver, SimulatedDevice):
    """The simulated SVH (driver name ``"sim"``); see the module docstring for the cascade."""

    name = "sim"

    def __init__(self, config: SimHandConfig | None = None, obj=None, clock: Clock | None = None) -> None:
        super().__init__()
        self.config = config or SimHandConfig()
        if isinstance(obj, str):
            obj = make_object(obj)
        self.obj = obj
        self._clock = clock
        self.model = None
        self.data = None
        self.n_warnings = 0
        self.n_clipped_commands = 0
        c = self.config
        self._kt = np.asarray(c.torque_constant_nm_per_a, float)
        self._i_max = np.asarray(c.current_limit_a, float)
        self._kp = np.asarray(c.kp_a_per_rad, float)
        self._kd = np.asarray(c.kd_a_s_per_rad, float)
        self._target = np.zeros(svh.N_CHANNELS)
        self._current = np.zeros(svh.N_CHANNELS)
        self._pending_s = 0.0

    # ------------------------------------------------------------------ lifecycle hooks
    def _do_connect(self) -> None:
        import mujoco

        self._mj = mujoco
        self.model, self.data = scene_mod.load_scene(self.obj, self.config.scene, self.config.physics_dt_s)
        m = self.model
        joint = [m.joint(n) for n in svh.JOINT_FULL_NAMES]
        self._qadr = np.array([j.qposadr[0] for j in joint])
        self._vadr = np.array([j.dofadr[0] for j in joint])
        self._act = np.array([m.actuator(n).id for n in svh.CHANNEL_FULL_NAMES])
        self._mocap = m.body(scene_mod.WRIST_MOCAP).mocapid[0]
        self._root = m.body(scene_mod.HAND_ROOT).id
        self._obj_body = m.body(scene_mod.OBJECT_BODY).id if self.obj is not None else None
        log.info("SimHand connected: %s", self.config)

    def _do_home(self) -> None:
        """Reset the simulation: joints at 0 (the homed pose), targets 0, wrist at its start."""
        self._mj.mj_resetData(self.model, self.data)
        self._mj.mj_forward(self.model, self.data)
        self._target[:] = 0.0
        self._current[:] = 0.0
        self._pending_s = 0.0
        self._warning_counts = self._warnings_now()

    def _do_disconnect(self) -> None:
        self.model = self.data = None

    # ------------------------------------------------------------------ read / write
    def _stamp(self) -> float:
        return self._clock.now_s() if self._clock is not None else float(self.data.time)

    def _do_read(self) -> HandState:
        d = self.data
        q = d.qpos[self._qadr]  # fancy indexing: already copies
        v = d.qvel[self._vadr]
        n = svh.N_CHANNELS
        return HandState(
            stamp_s=self._stamp(),
            channel_position_rad=q[:n].copy(),
            channel_velocity_rad_s=v[:n].copy(),
            channel_current_a=self._current.copy(),
            channel_torque_nm=self._kt * self._current,
            joint_position_rad=q,
            joint_velocity_rad_s=v,
        )

    def _do_write(self, command: HandCommand) -> Applied:
        applied = check_hand_targets(command.channel_target_rad)
        if applied.any_clipped:
            self.n_clipped_commands += 1
            log.debug("SVH targets clipped on channels %s", np.flatnonzero(applied.clipped).tolist())
        self._target[:] = applied.values
        return Applied(values=applied.values, clipped=applied.clipped, stamp_s=self._stamp())

    # ------------------------------------------------------------------ physics
    def cascade_current_a(self, q_rad: np.ndarray, q_dot_rad_s: np.ndarray) -> np.ndarray:
        """Current command (9,) [A] of the position loop for channel angles/velocities (9,)."""
        i = self._kp * (self._target - q_rad) - self._kd * q_dot_rad_s
        return np.clip(i, -self._i_max, self._i_max)

    def advance(self, dt_s: float) -> None:
        """Step the physics by ``dt_s`` [s] (rounded to whole physics steps; the remainder
        carries over), running the cascade at every step."""
        self._require("advance", DriverState.READY)
        if not np.isfinite(dt_s) or dt_s < 0:
            raise SimError(f"SimHand.advance(dt_s): dt_s must be finite and >= 0, got {dt_s}")
        h = self.config.physics_dt_s
        self._pending_s += dt_s
        n_steps = int(np.floor(self._pending_s / h + 1e-9))
        self._pending_s = max(self._pending_s - n_steps * h, 0.0)
        m, d, mj = self.model, self.data, self._mj
        qa, va, act = self._qadr[: svh.N_CHANNELS], self._vadr[: svh.N_CHANNELS], self._act
        for _ in range(n_steps):
            self._current = self.cascade_current_a(d.qpos[qa], d.qvel[va])
            d.ctrl[act] = self._kt * self._current
            mj.mj_step(m, d)
        self._check_warnings()

    def _warnings_now(self) -> np.ndarray:
        return self.data.warning.number.copy()

    def _check_warnings(self) -> None:
        if self.data.warning.number.tobytes() == self._warning_counts.tobytes():  # (the usual case, cheaply)
            return
        now = self._warnings_now()
        new = now - self._warning_counts
        if new.any():
            names = [self._mj.mjtWarning(i).name for i in np.flatnonzero(new)]
            self.n_warnings += int(new.sum())
            log.warning("MuJoCo warnings in the SVH simulation: %s", names)
        self._warning_counts = now

    # ------------------------------------------------------------------ wrist and object
    def set_wrist_pose(self, pos_m, quat_wxyz) -> None:
        """Command the wrist (flange) pose in the world: position (3,) [m], unit quaternion (4,)."""
        self._need_model("set_wrist_pose")
        p = checked_vector(pos_m, 3, "wrist position [m]")
        q = checked_vector(quat_wxyz, 4, "wrist quaternion (w, x, y, z)")
        norm = np.linalg.norm(q)
        if norm < 1e-9:
            raise InvalidCommandError("wrist quaternion (w, x, y, z) has zero norm; send a unit quaternion")
        self.data.mocap_pos[self._mocap] = p
        self.data.mocap_quat[self._mocap] = q / norm

    def wrist_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Actual flange pose: (position (3,) [m], quaternion (4,) w, x, y, z)."""
        self._need_model("wrist_pose")
        return self.data.xpos[self._root].copy(), self.data.xquat[self._root].copy()

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Object frame pose (bottom centre at rest): (position (3,) [m], quaternion (4,))."""
        self._need_object("object_pose")
        return self.data.xpos[self._obj_body].copy(), self.data.xquat[self._obj_body].copy()

    def place_object(self, pos_m, quat_wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Teleport the object (at rest) to a pose, e.g. out of reach to remove it."""
        self._need_object("place_object")
        jnt = self.model.body_jntadr[self._obj_body]
        qadr, vadr = self.model.jnt_qposadr[jnt], self.model.jnt_dofadr[jnt]
        self.data.qpos[qadr : qadr + 3] = checked_vector(pos_m, 3, "object position [m]")
        self.data.qpos[qadr + 3 : qadr + 7] = checked_vector(quat_wxyz, 4, "object quaternion")
        self.data.qvel[vadr : vadr + 6] = 0.0
        self._mj.mj_forward(self.model, self.data)

    def _need_model(self, call: str) -> None:
        if self.data is None:
            raise SimError(f"SimHand.{call}() needs a connected hand: call connect() first")

    def _need_object(self, call: str) -> None:
        self._need_model(call)
        if self._obj_body is None:
            raise SimError(f"SimHand.{call}(): this scene has no object; pass obj= (e.g. 'sphere') to SimHand")
