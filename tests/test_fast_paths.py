"""The optimised hot path of the shared 1 kHz exo + teleop loop (issue 15) against the
formulations it replaced (``tests/reference_formulations.py``), on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from hardware import uhex
from hardware.uhex_kinematics import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD, UHexKinematics
from tests import reference_formulations as ref


@pytest.fixture(scope="module")
def kinematics_pair():
    return UHexKinematics(), ref.ReferenceKinematics()


def test_linkage_grids_and_closure_solves_are_bit_identical(kinematics_pair, rng):
    """Every finger's warm-start grid, and Newton from random starts near and far (grid
    nodes), give the same bits as the full residual in every iteration."""
    fast, slow = kinematics_pair
    for a, b in zip(fast.fingers, slow.fingers):
        np.testing.assert_array_equal(a._grid, b._grid)
        assert a.crank0_rad == b.crank0_rad
        for _ in range(200):
            q1, q2 = rng.uniform(a._lo, a._hi)
            phi, psi = a._grid[rng.integers(0, a.GRID + 1), rng.integers(0, a.GRID + 1)] + rng.normal(0, 0.05, 2)
            assert a._newton(phi, psi, q1, q2) == b._newton(phi, psi, q1, q2)


def test_torque_jacobians_and_actuator_angles_are_bit_identical(kinematics_pair, rng):
    """On a random smooth path (warm starts from the last pose), random jumps (grid starts)
    and repeated poses (the memo), J, the per-finger j and theta equal the reference's."""
    fast, slow = kinematics_pair
    q = 0.5 * (HUMAN_LOWER_RAD + HUMAN_UPPER_RAD)
    for k in range(600):
        if k % 50 == 0:
            q = rng.uniform(HUMAN_LOWER_RAD, HUMAN_UPPER_RAD)
        elif k % 7:
            q = np.clip(q + rng.normal(0.0, 3e-3, uhex.N_JOINTS), HUMAN_LOWER_RAD, HUMAN_UPPER_RAD)
        jf, js = fast.torque_jacobians(q), slow.torque_jacobians(q)
        assert len(jf) == len(js) == uhex.N_ACTUATORS
        for a, b in zip(jf, js):
            np.testing.assert_array_equal(a, b)
            assert not a.flags.writeable
        np.testing.assert_array_equal(fast.actuator_jacobian(q), slow.actuator_jacobian(q))
        np.testing.assert_array_equal(fast.actuator_angles(q), slow.actuator_angles(q))
        tau = rng.normal(0.0, 0.2, uhex.N_ACTUATORS)
        np.testing.assert_array_equal(fast.joint_torques(q, tau), slow.joint_torques(q, tau))
        for a, b in zip(fast.fingers, slow.fingers):
            qf = q[fast.joint_slices[a.config.finger]]
            np.testing.assert_array_equal(a.torque_jacobian(qf), b.torque_jacobian(qf))
            assert a.actuator_angle(qf) == b.actuator_angle(qf)
