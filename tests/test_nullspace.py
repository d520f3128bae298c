"""Null-space rendering: exact rendering in range(j), limits, orthogonal residual, QP
cross-check (daqp), Jacobian-free invariants (hypothesis), the real U-HEx linkages."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hardware import uhex
from teleop.errors import TeleopConfigError
from teleop.nullspace import FINGER_SLICES, NullSpaceConfig, NullSpaceSolver

SIZES = [len(uhex.FINGER_JOINTS[f]) for f in uhex.FINGERS]


def random_jacobians(rng, abduction_zero=True):
    jacs = []
    for f in uhex.FINGERS:
        j = rng.uniform(0.2, 1.5, len(uhex.FINGER_JOINTS[f])) * rng.choice([-1, 1])
        if abduction_zero:
            j[[k for k, n in enumerate(uhex.FINGER_JOINTS[f]) if "Abduction" in n]] = 0.0
        jacs.append(j)
    return jacs


def test_desired_torque_in_range_of_j_is_rendered_exactly(rng):
    jacs = random_jacobians(rng)
    planted = rng.uniform(-0.3, 0.3, 5)
    tau_d = np.concatenate([j * t for j, t in zip(jacs, planted)])
    tau_a, err = NullSpaceSolver(NullSpaceConfig(effort_weight=0.0)).solve(tau_d, None, jacs)
    assert np.allclose(tau_a, planted, atol=1e-12)
    assert np.allclose(err, 0.0, atol=1e-12)


def test_limits_are_respected_and_reported(rng):
    jacs = random_jacobians(rng)
    tau_d = np.concatenate([j * 5.0 for j in jacs])  # asks for 5 N m per actuator
    limit = (0.4, 0.3, 0.3, 0.2, 0.2)
    r = NullSpaceSolver(NullSpaceConfig(actuator_limit_nm=limit)).solve_detailed(tau_d, None, jacs)
    assert np.allclose(np.abs(r.tau_actuator_nm), limit) and r.saturated.all()
    # the saturation loss is in the error: along j, |tau_d| - |j| L
    expect = [np.linalg.norm(j) * (5.0 - lim) for j, lim in zip(jacs, limit)]
    assert np.allclose(r.rendering_error_nm, expect)


def test_rendering_error_equals_orthogonal_residual(rng):
    jacs = random_jacobians(rng)
    tau_d = rng.normal(0, 0.05, 14)
    r = NullSpaceSolver(NullSpaceConfig(effort_weight=0.0, actuator_limit_nm=(10.0,) * 5)).solve_detailed(tau_d, None, jacs)
    for i, (f, j) in enumerate(zip(uhex.FINGERS, jacs)):
        td = tau_d[FINGER_SLICES[f]]
        residual = td - j * (j @ td) / (j @ j)
        assert r.rendering_error_nm[i] == pytest.approx(np.linalg.norm(residual), abs=1e-12)
        assert np.allclose(r.tau_null_nm[FINGER_SLICES[f]], residual)
        assert abs(residual @ j) < 1e-12  # orthogonal to the linkage's direction


def test_abduction_torque_is_never_rendered():
    jacs = [np.array([0.5, 0, 0.8, 0, 0.6]), np.array([0.0, 1.0, 0.7]), np.ones(2), np.ones(2), np.ones(2)]
    tau_d = np.zeros(14)
    tau_d[uhex.joint_index("Index_MCP_Abduction")] = 0.1
    tau_a, err = NullSpaceSolver().solve(tau_d, None, jacs)
    assert np.allclose(tau_a, 0.0) and err[1] == pytest.approx(0.1)


def test_closed_form_matches_qp_solved_by_daqp(rng):
    from qpsolvers import solve_qp

    cfg = NullSpaceConfig(joint_weights=tuple(rng.uniform(0.5, 2.0, 14)), effort_weight=1e-3, actuator_limit_nm=(0.1,) * 5)
    solver = NullSpaceSolver(cfg)
    w = np.asarray(cfg.joint_weights)
    for _ in range(20):
        jacs = random_jacobians(rng)
        tau_d = rng.normal(0, 0.15, 14)
        big_j = np.zeros((14, 5))
        for i, f in enumerate(uhex.FINGERS):
            big_j[FINGER_SLICES[f], i] = jacs[i]
        p = big_j.T @ (w[:, None] * big_j) + cfg.effort_weight * np.eye(5)
        q = -big_j.T @ (w * tau_d)
        x = solve_qp(p, q, lb=-0.1 * np.ones(5), ub=0.1 * np.ones(5), solver="daqp")
        tau_a, _ = solver.solve(tau_d, None, jacs)
        assert np.allclose(tau_a, x, atol=1e-9)


def test_weights_prefer_a_joint():
    jacs = [np.array([1.0, 0, 1.0, 0, 1.0]), np.array([0.0, 1.0, 0.5]), np.ones(2), np.ones(2), np.ones(2)]
    tau_d = np.zeros(14)
    s = FINGER_SLICES["Index"]
    tau_d[s] = [0.0, 0.0, 0.1]  # only PIP torque wanted; the linkage gives MCP:PIP = 2:1
    plain, _ = NullSpaceSolver(NullSpaceConfig(effort_weight=0)).solve(tau_d, None, jacs)
    w = np.ones(14)
    w[s.start + 2] = 100.0
    pip_first, _ = NullSpaceSolver(NullSpaceConfig(joint_weights=tuple(w), effort_weight=0)).solve(tau_d, None, jacs)
    assert plain[1] == pytest.approx(0.1 * 0.5 / 1.25)
    assert abs(pip_first[1] * 0.5 - 0.1) < abs(plain[1] * 0.5 - 0.1)  # PIP torque closer to 0.1


def test_singular_linkage_prefers_zero_effort():
    jacs = [np.zeros(5), np.zeros(3), np.ones(2), np.ones(2), np.ones(2)]
    tau_a, err = NullSpaceSolver().solve(np.full(14, 0.1), None, jacs)
    assert tau_a[0] == 0.0 and tau_a[1] == 0.0
    assert err[0] == pytest.approx(np.linalg.norm(np.full(5, 0.1)))


jac_strategy = st.tuples(*[arrays(float, n, elements=st.floats(-2, 2)) for n in SIZES])
torque_strategy = arrays(float, 14, elements=st.floats(-1, 1))


@settings(max_examples=80, deadline=None)
@given(jac_strategy, torque_strategy, st.floats(0.05, 2.0))
def test_jacobian_free_invariants(jacs, tau_d, scale):
    jacs = list(jacs)
    solver = NullSpaceSolver(NullSpaceConfig(actuator_limit_nm=(0.3,) * 5))
    r = solver.solve_detailed(tau_d, None, jacs)
    norms = [np.linalg.norm(tau_d[FINGER_SLICES[f]]) for f in uhex.FINGERS]
    assert np.all(np.abs(r.tau_actuator_nm) <= 0.3)  # limits
    assert np.all(r.rendering_error_nm <= np.array(norms) + 1e-12)  # never worse than rendering nothing
    for i, j in enumerate(jacs):  # the actuator never pushes against the desired torque
        assert r.tau_actuator_nm[i] * (j @ tau_d[FINGER_SLICES[uhex.FINGERS[i]]]) >= -1e-15
    assert np.allclose(np.concatenate(jacs) * np.repeat(r.tau_actuator_nm, SIZES), r.tau_rendered_nm)
    # zero in, zero out; fingers are independent
    assert np.all(solver.solve(np.zeros(14), None, jacs)[0] == 0.0)
    other = tau_d.copy()
    other[FINGER_SLICES["Thumb"]] += 0.5
    assert np.allclose(solver.solve(other, None, jacs)[0][1:], r.tau_actuator_nm[1:])
    # scaling the linkage by c scales the command by 1/c and leaves the rendered torque (no limits)
    free = NullSpaceSolver(NullSpaceConfig(effort_weight=0.0, actuator_limit_nm=(1e9,) * 5))
    a = free.solve_detailed(tau_d, None, jacs)
    b = free.solve_detailed(tau_d, None, [scale * j for j in jacs])
    for i, f in enumerate(uhex.FINGERS):
        if not (a.saturated[i] or b.saturated[i]):  # a near-zero j can still hit 1e9 N m
            assert np.allclose(a.tau_rendered_nm[FINGER_SLICES[f]], b.tau_rendered_nm[FINGER_SLICES[f]], atol=1e-9)
            assert a.tau_actuator_nm[i] == pytest.approx(scale * b.tau_actuator_nm[i], rel=1e-9, abs=1e-12)


def test_with_the_uhex_linkages():
    from hardware.uhex_kinematics import UHexKinematics

    kin = UHexKinematics()
    q14 = np.array([0.2, 0.3, 0.4, 0.0, 0.5, 0.1, 0.6, 0.7, 0.5, 0.6, 0.5, 0.6, 0.4, 0.5])
    cfg = NullSpaceConfig(actuator_limit_nm=tuple(kin.actuator_limit_nm), effort_weight=0.0)
    solver = NullSpaceSolver(cfg, kinematics=kin)
    jacs = kin.torque_jacobians(q14)
    tau_d = np.concatenate([j * 0.1 for j in jacs])
    tau_a, err = solver.solve(tau_d, q14)  # Jacobians from the kinematics
    assert np.allclose(tau_a, 0.1) and np.all(err < 1e-9)


def test_bad_input_is_rejected():
    solver = NullSpaceSolver()
    with pytest.raises(TeleopConfigError, match="pass the Jacobians"):
        solver.solve(np.zeros(14), np.zeros(14))
    with pytest.raises(TeleopConfigError, match="Index Jacobian must be 3"):
        solver.solve(np.zeros(14), None, [np.ones(5), np.ones(2), np.ones(2), np.ones(2), np.ones(2)])
    with pytest.raises(TeleopConfigError, match="14 finite desired"):
        solver.solve(np.zeros(13), None, [np.ones(n) for n in SIZES])
    with pytest.raises(TeleopConfigError, match="joint_weights"):
        NullSpaceConfig(joint_weights=(1.0,) * 13)
    with pytest.raises(TeleopConfigError, match="unknown keys"):
        NullSpaceConfig.from_dict({"weights": []})


def test_config_from_toml(tmp_path):
    path = tmp_path / "teleop.toml"
    path.write_text("[nullspace]\neffort_weight = 0.01\nactuator_limit_nm = [0.3, 0.3, 0.3, 0.2, 0.2]\n")
    assert NullSpaceConfig.from_toml(path) == NullSpaceConfig(effort_weight=0.01, actuator_limit_nm=(0.3, 0.3, 0.3, 0.2, 0.2))


def test_law_chain_resists_the_operator_closing_on_an_object():
    """Hand current (index pressing while closing) → reflection → rendering → passivity:
    the index actuator resists flexion and, against a closing finger, is left untouched."""
    from hardware import svh
    from teleop.calibration import Calibration
    from teleop.force_reflection import ForceReflection
    from teleop.mapping import JointMapping
    from teleop.passivity import PassivityConfig, PassivityController

    mapping = JointMapping(Calibration.nominal())
    current = np.zeros(9)
    current[svh.CHANNEL_NAMES.index("Index_Finger_Proximal")] = 0.4
    current[svh.CHANNEL_NAMES.index("Index_Finger_Distal")] = 0.3
    tau14 = ForceReflection(mapping.jacobian()).operator_torques(current)
    jacs = [np.array([0.3, 0, 0.5, 0, 0.4]), np.array([0.0, 0.8, 0.5]), np.ones(2), np.ones(2), np.ones(2)]
    tau_a, err = NullSpaceSolver().solve(tau14, None, jacs)
    assert tau_a[1] < 0 and np.allclose(np.delete(tau_a, 1), 0.0)
    # a heavy port from the start (the default assumes a light one until identified)
    pc = PassivityController(1e-3, config=PassivityConfig(initial_mass_nm_s_rad=1.0))
    v = np.array([0.0, 0.5, 0.0, 0.0, 0.0])  # the operator keeps closing
    for k in range(10):
        out = pc.filter(v * k * 1e-3, tau_a)  # the actuator angles
    assert np.array_equal(out, tau_a) and pc.energy_j[1] > 0  # the network absorbs energy
