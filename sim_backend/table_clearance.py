"""How far the open SVH stays above the table at a wrist pose (MuJoCo's signed geom distances).

The SVH's open thumb hangs ~8 cm below the wrist (palm down): a palm-down pre-grasp over a
small object would put it into the table. ``open_hand_table_distance_m`` is the smallest
signed distance between any hand geom and the table top (negative: penetration), the hand
open (every channel at 0) or at ``q_rad``, the wrist at ``wrist_pos_m`` / ``wrist_quat_wxyz``.
"""

from __future__ import annotations

import numpy as np

from hardware.types import HandCommand
from sim_backend.scene import SceneConfig
from sim_backend.sim_hand import SimHand, SimHandConfig

#: Time the hand is given to take its posture at the wrist pose [s].
SETTLE_S = 0.2


def open_hand_table_distance_m(wrist_pos_m, wrist_quat_wxyz, table_top_z_m: float, q_rad=None) -> float:
    """Smallest signed distance [m] between the hand (at ``q_rad`` (9,), default open) and the
    table whose top is at ``table_top_z_m``, the wrist at the pose given (world frame)."""
    import mujoco

    pos = np.asarray(wrist_pos_m, float)
    quat = np.asarray(wrist_quat_wxyz, float)
    # the wrist well above the table while the hand settles; the distance is then shifted down
    lift_m = 0.5
    scene = SceneConfig(table_top_z_m=float(table_top_z_m), wrist_pos_m=tuple(pos + [0.0, 0.0, lift_m]),
                        wrist_quat_wxyz=tuple(quat / np.linalg.norm(quat)))
    hand = SimHand(SimHandConfig(scene=scene))
    hand.connect()
    try:
        hand.home()
        hand.write(HandCommand(np.zeros(9) if q_rad is None else np.asarray(q_rad, float)))
        for _ in range(round(SETTLE_S / 0.01)):
            hand.advance(0.01)
        m, d = hand.model, hand.data
        root, table = m.body(hand._root).id, m.geom("table").id
        geoms = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == root]
        above = min(mujoco.mj_geomDistance(m, d, g, table, 1.0, None) for g in geoms)
        wrist_z = float(d.xpos[hand._root][2])
        return float(above - (wrist_z - pos[2]))
    finally:
        hand.disconnect()
