"""The simulated lift test (the paper's Gazebo evaluation, in MuJoCo).

One trial, in lockstep at ``period_s`` per cycle with the SVH's position-current cascade:

1. the object stands on the table at its pose (bottom centre ``object_pos_m``, yaw); the hand
   starts open (every channel at 0: a thumb already in opposition would reach the table)
   ``clearance_m`` above the pre-grasp wrist pose (palm down);
2. approach: the wrist descends to the pre-grasp pose (``approach_s``);
3. move in until contact: it keeps descending at ``move_in_speed_m_s`` until the hand pushes
   on the object with more than ``contact_force_n``, then ``press_m`` further or until it
   pushes with ``press_force_n`` (at most ``max_move_in_m`` in all);
4. close: the channel targets move from 0 to the grasp (``targets_rad`` +
   ``squeeze_rad`` on the flexion channels and ``opposition_squeeze_rad`` on the thumb's
   opposition: the cascade then presses with its current limit where the fingers and the
   thumb meet the object) along ``plan_close``'s samples (a linear ramp over ``close_s``
   without one), then ``settle_s``;
5. lift the wrist 10 cm (``lift_m``) in ``lift_s``; hold ``hold_s`` (10 s).

Success: after the hold, the object is still ``≥ lift_m / 2`` above its rest height and
within ``slip_m`` of where it sat in the hand at the end of the lift. Failures:
``collided`` (the hand touched the object or the table before it reached the pre-grasp
pose, or the object moved more than ``slip_m`` before closing), ``missed`` (the object
never came up: below ``lift_m / 4`` at the end of the lift), ``slipped`` (it came up and fell
or slid in the hand during the hold). Optionally the lift margin: after a successful hold a
downward force on the object grows at ``margin_rate_n_s`` until the object slides
``slip_m`` in the hand (or ``margin_max_n``): the extra load the grasp resists [N].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hardware import svh
from hardware.types import HandCommand
from sim_backend.errors import SimError
from sim_backend.scene import SceneConfig
from sim_backend.sim_hand import SimHand, SimHandConfig

FAILURES = ("collided", "missed", "slipped")  # the experiment adds "ik_failed" and "perception"
#: Channels that flex (close onto the object); the others (opposition, spread) shape the hand.
FLEXION_CHANNELS = np.array([0, 2, 3, 4, 5, 6, 7])
OPPOSITION_CHANNEL = 1


@dataclass(frozen=True)
class LiftConfig:
    """Timing [s], distances [m], forces [N] of a trial (see the module docstring)."""

    period_s: float = 0.01
    clearance_m: float = 0.06
    approach_s: float = 0.5
    move_in_speed_m_s: float = 0.05
    max_move_in_m: float = 0.04
    contact_force_n: float = 1.0
    press_m: float = 0.008
    press_force_n: float = 5.0
    close_s: float = 0.8
    settle_s: float = 0.4
    squeeze_rad: float = 0.3
    opposition_squeeze_rad: float = 0.3
    lift_m: float = 0.10
    lift_s: float = 1.0
    hold_s: float = 10.0
    slip_m: float = 0.02
    margin: bool = False
    margin_rate_n_s: float = 10.0
    margin_max_n: float = 30.0


@dataclass
class LiftResult:
    """success; failure ("" or one of ``FAILURES``); lift_m (object height gain after the
    hold); move_in_m (distance moved in after the pre-grasp pose); margin_n (extra downward
    load resisted, NaN when not measured); sim_s; n_warnings; image (H, W, 3) uint8 of the
    final scene when rendered."""

    success: bool
    failure: str
    lift_m: float
    move_in_m: float
    margin_n: float
    sim_s: float
    n_warnings: int
    image: np.ndarray | None = None


def squeeze_rad(c: LiftConfig) -> np.ndarray:
    """What the close adds to the grasp's targets per channel (9,) [rad]: ``squeeze_rad`` on
    the flexion channels, ``opposition_squeeze_rad`` on the thumb's opposition, 0 on the spread."""
    add = np.zeros(svh.N_CHANNELS)
    add[FLEXION_CHANNELS] = c.squeeze_rad
    add[OPPOSITION_CHANNEL] = c.opposition_squeeze_rad
    return add


def yaw_quat_wxyz(yaw_rad: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation about world z."""
    return np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])


def lift_trial(obj, object_pos_m, object_yaw_rad: float, wrist_pos_m, wrist_quat_wxyz, targets_rad,
               config: LiftConfig | None = None, render: str = "never", image_size=(240, 320),
               plan_close=None) -> LiftResult:
    """Run one trial of ``obj`` (a ``SimObject``); ``wrist_*`` is the pre-grasp wrist pose in
    the world, ``targets_rad`` (9,) the grasp's channel angles. ``object_pos_m`` (3,): the
    object's bottom centre (its z is the table top). ``render``: "never", "failure" or
    "always" (a picture of the final scene, offscreen: MUJOCO_GL=egl or osmesa).
    ``plan_close(q_from (9,), q_to (9,), period_s) -> (n, 9)``: the closing motion's command
    samples, one per period (e.g. a ruckig plan); default a linear ramp over ``close_s``."""

    c = config or LiftConfig()
    targets = np.asarray(targets_rad, dtype=float)
    if targets.shape != (svh.N_CHANNELS,) or not np.all(np.isfinite(targets)):
        raise SimError(f"lift_trial: targets_rad must be 9 finite channel angles, got {targets_rad!r}")
    pos = np.asarray(object_pos_m, dtype=float)
    wrist = np.asarray(wrist_pos_m, dtype=float)
    quat = np.asarray(wrist_quat_wxyz, dtype=float)
    start = wrist + [0.0, 0.0, c.clearance_m]
    scene = SceneConfig(table_top_z_m=float(pos[2]), object_xy_m=(float(pos[0]), float(pos[1])),
                        wrist_pos_m=tuple(start), wrist_quat_wxyz=tuple(quat / np.linalg.norm(quat)))
    hand = SimHand(SimHandConfig(scene=scene), obj=obj)
    hand.connect()
    try:
        hand.home()
        hand.place_object(pos, yaw_quat_wxyz(object_yaw_rad))
        grasp = np.clip(targets + squeeze_rad(c), svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)
        pre = np.zeros(svh.N_CHANNELS)
        probe = _Probe(hand)
        result = _run(hand, probe, c, start, wrist, quat, pre, grasp, plan_close)
        if render == "always" or (render == "failure" and not result.success):
            result.image = render_scene(hand, image_size)
        return result
    finally:
        hand.disconnect()


class _Probe:
    """Contacts of the hand with the object and the table, and the object's pose."""

    def __init__(self, hand):
        import mujoco

        m = hand.model
        self.mj, self.hand = mujoco, hand
        root = m.body(hand._root).id
        self.hand_geoms = {g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == root}
        self.obj_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == hand._obj_body}
        self.table = m.geom("table").id
        self._f = np.zeros(6)

    def hand_force_on(self, geoms) -> float:
        """Sum of normal forces [N] between hand geoms and ``geoms``."""
        d, total = self.hand.data, 0.0
        for i in range(d.ncon):
            con = d.contact[i]
            a, b = con.geom1, con.geom2
            if (a in self.hand_geoms and b in geoms) or (b in self.hand_geoms and a in geoms):
                self.mj.mj_contactForce(self.hand.model, d, i, self._f)
                total += abs(self._f[0])
        return total

    def object_force(self) -> float:
        return self.hand_force_on(self.obj_geoms)

    def touches(self) -> bool:
        return self.hand_force_on(self.obj_geoms | {self.table}) > 0.0

    def object_in_wrist(self) -> np.ndarray:
        """Object position in the wrist frame (3,) [m]."""
        d, h = self.hand.data, self.hand
        R = d.xmat[h._root].reshape(3, 3)
        return R.T @ (d.xpos[h._obj_body] - d.xpos[h._root])


def _run(hand, probe: _Probe, c: LiftConfig, start, wrist, quat, pre, grasp, plan_close=None) -> LiftResult:

    dt = c.period_s
    z_rest = hand.object_pose()[0].copy()

    def steps(seconds):
        return max(1, round(seconds / dt))

    def result(success, failure, move_in=0.0, margin=np.nan):
        lift = float(hand.object_pose()[0][2] - z_rest[2])
        return LiftResult(success, failure, lift, move_in, margin, float(hand.data.time), hand.n_warnings)

    hand.write(HandCommand(pre))
    for k in range(steps(0.2)):  # the hand takes its pre-shape in the air
        hand.advance(dt)
    n = steps(c.approach_s)
    for k in range(1, n + 1):
        hand.set_wrist_pose(start + (wrist - start) * k / n, quat)
        hand.advance(dt)
        if probe.touches():
            return result(False, "collided")
    z, move_in, contact_at = wrist.copy(), 0.0, None
    while move_in < c.max_move_in_m:
        if contact_at is None and probe.object_force() >= c.contact_force_n:
            contact_at = move_in
        if contact_at is not None and (move_in >= contact_at + c.press_m
                                       or probe.object_force() >= c.press_force_n):
            break
        move_in += c.move_in_speed_m_s * dt
        z = wrist - [0.0, 0.0, move_in]
        hand.set_wrist_pose(z, quat)
        hand.advance(dt)
    if np.linalg.norm(hand.object_pose()[0] - z_rest) > c.slip_m:
        return result(False, "collided", move_in)
    if plan_close is None:
        n = steps(c.close_s)
        closing = [pre + (grasp - pre) * k / n for k in range(1, n + 1)]
    else:
        closing = plan_close(pre, grasp, dt)
    for q in closing:
        hand.write(HandCommand(np.asarray(q, float)))
        hand.advance(dt)
    for k in range(steps(c.settle_s)):
        hand.advance(dt)
    n = steps(c.lift_s)
    for k in range(1, n + 1):
        hand.set_wrist_pose(z + [0.0, 0.0, c.lift_m * k / n], quat)
        hand.advance(dt)
    if hand.object_pose()[0][2] - z_rest[2] < c.lift_m / 4:
        return result(False, "missed", move_in)
    in_hand = probe.object_in_wrist()
    for k in range(steps(c.hold_s)):
        hand.advance(dt)
    held = (hand.object_pose()[0][2] - z_rest[2] >= c.lift_m / 2
            and np.linalg.norm(probe.object_in_wrist() - in_hand) <= c.slip_m)
    if not held:
        return result(False, "slipped", move_in)
    margin = np.nan
    if c.margin:
        margin = _margin(hand, probe, c, probe.object_in_wrist())
    return result(True, "", move_in, margin)


def _margin(hand, probe: _Probe, c: LiftConfig, in_hand) -> float:
    """Downward force [N] on the object at which it slides ``slip_m`` in the hand."""
    body = hand._obj_body
    force = 0.0
    try:
        while force < c.margin_max_n:
            force += c.margin_rate_n_s * c.period_s
            hand.data.xfrc_applied[body, 2] = -force
            hand.advance(c.period_s)
            if np.linalg.norm(probe.object_in_wrist() - in_hand) > c.slip_m:
                return force
        return c.margin_max_n
    finally:
        hand.data.xfrc_applied[body, :] = 0.0


def render_scene(hand, size=(240, 320)) -> np.ndarray:
    """An offscreen picture (H, W, 3) uint8 of the hand's scene, looking at the object."""
    import mujoco

    m, d = hand.model, hand.data
    renderer = mujoco.Renderer(m, int(size[0]), int(size[1]))
    try:
        cam = mujoco.MjvCamera()
        target = d.xpos[hand._obj_body] if hand._obj_body is not None else d.xpos[hand._root]
        cam.lookat[:] = 0.5 * (target + d.xpos[hand._root])  # object and hand both in view
        # an object that fell off the table would put the camera under the table top (a black picture)
        cam.lookat[2] = max(cam.lookat[2], hand.config.scene.table_top_z_m)
        cam.distance, cam.azimuth, cam.elevation = 0.6, 135.0, -20.0
        renderer.update_scene(d, camera=cam)
        return renderer.render().copy()
    finally:
        renderer.close()
