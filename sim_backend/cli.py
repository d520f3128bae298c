"""``exograsp sim ...``: commands of the simulation backend.

``exograsp sim smoke [--object sphere|glass] [--seconds S]`` runs the simulated SVH once,
in lockstep: the wrist descends over the object (palm down), the hand closes, the wrist
lifts, and the command prints what happened (channel positions and currents, how far the
object was lifted, the real-time factor).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hardware import svh

#: Where the object's grasp point sits in the hand frame: x, z fixed under the proximal
#: phalanges; y (out of the palm) = palm face + the object's half height - an 8 mm press.
GRASP_X_M, GRASP_Z_M, PALM_FACE_Y_M, PRESS_M = -0.01, 0.10, 0.019, 0.008
#: Closing posture: near the upper limits, where the fingers stay clear of each other in free
#: air, also on the way there (≥ 1 mm apart: full closure with spread 0 puts the middle finger into the ring finger
#: and the thumb tip into the index; ``tests/test_synergy_ik.py`` checks the clearance).
GRASP_TARGET_RAD = svh.CHANNEL_UPPER_RAD * np.array([1, 0.6, 1, 0.6, 1, 0.6, 1, 1, 0.3])
PALM_DOWN_R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # hand → world


def grasp_wrist_pos_m(obj, table_top_z_m: float, offset_hand_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Wrist position (3,) [m], palm down, that puts the grasp point (``GRASP_X_M``, palm face
    + half the object's height - ``PRESS_M``, ``GRASP_Z_M``) + ``offset_hand_m`` (hand frame)
    at the centre of ``obj`` (a ``SimObject``) standing at the origin of the table top."""
    top_z = float(obj.vertices_m[:, 2].max())
    centre = np.array([0.0, 0.0, table_top_z_m + 0.5 * top_z])
    grasp_h = np.array([GRASP_X_M, PALM_FACE_Y_M + 0.5 * top_z - PRESS_M, GRASP_Z_M])
    return centre - PALM_DOWN_R @ (grasp_h + np.asarray(offset_hand_m, dtype=float))


@dataclass(frozen=True)
class SmokeResult:
    """What a smoke grasp did: final ``HandState``, object lift [m], sim/wall seconds, warnings."""

    state: object
    targets_rad: np.ndarray
    lift_m: float
    sim_s: float
    wall_s: float
    n_warnings: int

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / max(self.wall_s, 1e-9)


def smoke_grasp(obj="sphere", seconds: float = 4.0, period_s: float = 0.01, progress: bool = False,
                targets_rad=None) -> SmokeResult:
    """Approach (15 % of ``seconds``), close to ``targets_rad`` (9,) (default
    ``GRASP_TARGET_RAD``; 30 %), lift 0.1 m (25 %), hold (30 %), in lockstep at ``period_s``
    per cycle; ``obj`` is a ``SimObject`` or an object name. Returns the outcome."""
    from hardware.types import HandCommand, check_hand_targets
    from sim_backend.objects import make_object
    from sim_backend.scene import SceneConfig, palm_down_quat_wxyz
    from sim_backend.sim_hand import SimHand, SimHandConfig

    targets = GRASP_TARGET_RAD if targets_rad is None else check_hand_targets(targets_rad).values
    obj = make_object(obj) if isinstance(obj, str) else obj
    grasp = grasp_wrist_pos_m(obj, SceneConfig().table_top_z_m)
    above, lifted = grasp + [0.0, 0.0, 0.08], grasp + [0.0, 0.0, 0.10]
    quat = np.array(palm_down_quat_wxyz())
    hand = SimHand(SimHandConfig(scene=SceneConfig(wrist_pos_m=tuple(above), wrist_quat_wxyz=tuple(quat))), obj=obj)
    hand.connect()
    hand.home()
    z_rest = hand.object_pose()[0][2]
    phases = [(0.15, lambda s: hand.set_wrist_pose(above + (grasp - above) * s, quat)),
              (0.30, lambda s: hand.write(HandCommand(targets * min(1.0, 1.25 * s)))),
              (0.25, lambda s: hand.set_wrist_pose(grasp + (lifted - grasp) * s, quat)),
              (0.30, lambda s: None)]
    from tqdm import tqdm

    n_total = int(round(seconds / period_s))
    bar = tqdm(total=n_total, desc="smoke grasp", unit="cycle", disable=not progress)
    t0 = time.perf_counter()
    for frac, act in phases:
        n = max(1, int(round(frac * n_total)))
        for k in range(n):
            act(k / n)
            hand.advance(period_s)
            bar.update(1)
    wall_s = time.perf_counter() - t0
    bar.close()
    state = hand.read()
    lift = float(hand.object_pose()[0][2] - z_rest)
    sim_s = float(hand.data.time)
    hand.disconnect()
    return SmokeResult(state, np.array(targets), lift, sim_s, wall_s, hand.n_warnings)


def _cmd_smoke(args) -> int:
    import sys

    from sim_backend.errors import SimError

    if not args.seconds >= 1.0:
        print(f"error: --seconds must be at least 1 (approach, close, lift, hold), got {args.seconds}", file=sys.stderr)
        return 2
    try:
        r = smoke_grasp(args.object, args.seconds, progress=True)
    except SimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    s = r.state
    print(f"SVH smoke grasp on {args.object!r}: {r.sim_s:.2f} s simulated in {r.wall_s:.2f} s wall "
          f"(real-time factor {r.real_time_factor:.1f}x), MuJoCo warnings: {r.n_warnings}")
    print(f"{'channel':<24}{'target rad':>11}{'final rad':>11}{'current A':>11}{'limit A':>9}{'torque Nm':>11}")
    for i, name in enumerate(svh.CHANNEL_NAMES):
        print(f"{name:<24}{r.targets_rad[i]:>11.3f}{s.channel_position_rad[i]:>11.3f}{s.channel_current_a[i]:>11.3f}"
              f"{svh.CURRENT_LIMIT_A[i]:>9.3f}{s.channel_torque_nm[i]:>11.3f}")
    held = r.lift_m > 0.05
    print(f"object lifted by {r.lift_m * 1000:.1f} mm (wrist lifted 100 mm): {'held' if held else 'DROPPED'}")
    return 0 if held and r.n_warnings == 0 else 1


def register(subparsers) -> None:
    """Add ``sim`` and its subcommands to the root parser's ``subparsers``."""
    p = subparsers.add_parser("sim", help="simulation backend (MuJoCo SVH)",
                              description="Commands of the simulated SVH hand and its scene.")
    sub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    smoke = sub.add_parser(
        "smoke", help="grasp and lift an object with the simulated SVH, print the outcome",
        description="Lockstep run: approach palm down, close all fingers, lift 0.1 m, hold. "
                    "Exit status 0 when the object is held and MuJoCo raised no warning.")
    smoke.add_argument("--object", default="sphere", help="sphere, glass or a mesh path (default: sphere)")
    smoke.add_argument("--seconds", type=float, default=4.0, help="simulated duration [s] (default: 4)")
    smoke.set_defaults(func=_cmd_smoke)
