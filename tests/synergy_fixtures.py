"""A synergy space fit on plausible SVH postures: the Feix grasps marked SVH-feasible and the
open configurations (``sim_backend/postures``), mapped to channels by the nominal teleop
joint mapping; and self-colliding synergy targets drawn from it with a fixed seed."""

import numpy as np

from learning.self_collision import SelfCollision
from learning.synergies import SynergySpace
from sim_backend.postures.loader import PostureLibrary
from teleop.calibration import Calibration
from teleop.mapping import JointMapping


def posture_channels() -> np.ndarray:
    """(31, 9) channel postures [rad]: 26 feasible Feix grasps + 5 open configurations."""
    lib = PostureLibrary()
    mapping = JointMapping(Calibration.nominal())
    postures = [p for p in lib.grasps.values() if p.svh_feasible] + list(lib.open.values())
    return np.array([mapping.map(p.q_rad) for p in postures])


def posture_space(n_components: int = 3) -> SynergySpace:
    return SynergySpace(n_components=n_components).fit(posture_channels())


def colliding_targets(space: SynergySpace, collision: SelfCollision, n: int, seed: int = 0,
                      widen: float = 0.0) -> np.ndarray:
    """``n`` synergy targets (n, l) drawn uniformly from the demonstrations' box (widened by
    ``widen`` of its size on each side), kept where they are inside the channel limits and
    some pair penetrates (pinocchio/coal)."""
    rng = np.random.default_rng(seed)
    lo, hi = space.s_min_, space.s_max_
    lo, hi = lo - widen * (hi - lo), hi + widen * (hi - lo)
    out = []
    while len(out) < n:
        s = rng.uniform(lo, hi)
        if space.channel_limits_violation(s).max() == 0.0 and \
                collision.distances(space.inverse_transform(s)).min() < 0.0:
            out.append(s)
    return np.array(out)
