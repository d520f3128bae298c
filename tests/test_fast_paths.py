"""The optimised hot path of the shared 1 kHz exo + teleop loop (issue 15) against the
formulations it replaced (``tests/reference_formulations.py``), on random inputs."""

from __future__ import annotations

import numpy as np
import pytest

from hardware import all_finite, uhex
from hardware.uhex_kinematics import HUMAN_LOWER_RAD, HUMAN_UPPER_RAD, UHexKinematics
from teleop.bus import codec
from teleop.errors import CodecError, TeleopConfigError
from teleop.passivity import PassivityConfig, PassivityController
from teleop.safety import ExoGuard, ExoLimits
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


def _passivity_inputs(rng, n_ports: int, n_steps: int):
    """Actuator angles of a port pushed back and forth (random walks of velocity, rests
    without motion), commands from zero to past the limit, the applied torque sometimes
    clipped or zeroed by the driver, some cycles without a command."""
    v = np.cumsum(rng.normal(0.0, 0.05, (n_steps, n_ports)), axis=0)
    v[n_steps // 3: n_steps // 2] = 0.0
    q = np.cumsum(v * 1e-3, axis=0)
    f = rng.normal(0.0, 0.3, (n_steps, n_ports)) * rng.choice([0.0, 0.1, 1.0, 3.0], (n_steps, 1))
    f += -2.0 * v * rng.uniform(0, 1, (1, n_ports))  # partly a damper, partly pushing along v
    return q, f, rng.random(n_steps) < 0.05, rng.random(n_steps) < 0.1


@pytest.mark.parametrize("n_ports, config", [
    (5, PassivityConfig()), (5, PassivityConfig(credit_limit_j=1e-5, torque_limit_nm=(0.3, 0.35, 0.35, 0.3, 0.25))),
    (1, PassivityConfig(port_mass_nm_s_rad=0.05)), (12, PassivityConfig(enabled=False)),
    (7, PassivityConfig(initial_mass_nm_s_rad=0.5, velocity_gate_rad_s=0.05))])
def test_passivity_controller_equals_the_vectorised_form(rng, n_ports, config):
    """Every output and attribute of every step, on a sequence that reaches the full force,
    force reduction, the damper, the fallback (no factor keeps the budget), saturation and
    the covariance bound. The compiled identification sums in another order than ``einsum``,
    so each step starts the reference from the compiled one's identification state and both
    must agree to 1e-9 (the identification cancels digits; a last-bit difference would otherwise grow over 3000 steps)."""
    fast, slow = PassivityController(1e-3, n_ports, config), ref.PassivityController(1e-3, n_ports, config)
    q, f, no_command, clipped = _passivity_inputs(rng, n_ports, 3000)
    seen = {"reduced": 0, "damped": 0, "zero": 0, "saturated": 0}
    close = dict(rtol=1e-9, atol=1e-18)
    for k in range(q.shape[0]):
        slow.response.theta, slow.response.p = fast.response.theta.copy(), fast.response.p.copy()
        slow.response.phi, slow.response.kappa = fast.response.phi.copy(), fast.response.kappa.copy()
        if no_command[k]:
            fast.observe(q[k]), slow.observe(q[k])
        else:
            np.testing.assert_allclose(fast.filter(q[k], f[k]), slow.filter(q[k], f[k]), **close)
            if clipped[k]:
                tau = np.clip(slow.observer.tau_held_nm, -0.2, 0.2) * rng.choice([0.0, 1.0])
                fast.applied(tau), slow.applied(tau)
        for name in ("energy_j", "budget_j", "velocity_rad_s", "kappa", "forfeited_j", "alpha", "force_scale",
                     "reduced", "saturated"):
            np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), err_msg=f"{name} at step {k}", **close)
        for name in ("theta", "p", "phi"):
            a, b = getattr(fast.response, name), getattr(slow.response, name)
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max(), err_msg=name)
        seen["reduced"] += int(np.any((slow.force_scale > 0) & (slow.force_scale < 1)))
        seen["damped"] += int(np.any(slow.alpha > 0))
        seen["zero"] += int(np.any(slow.force_scale == 0))
        seen["saturated"] += int(np.any(slow.saturated))
    if config.enabled and n_ports >= 5:
        assert min(seen.values()) > 0, seen


def test_passivity_refuses_non_finite_input_as_before():
    for bad in ([0.0, np.nan, 0.0, 0.0, 0.0], [np.inf, -np.inf, 0, 0, 0], [0.0] * 4):
        for pc in (PassivityController(1e-3), ref.PassivityController(1e-3)):
            with pytest.raises(TeleopConfigError):
                pc.filter(np.zeros(5), bad)
    big = [1e308, 1e308, 0.0, 0.0, 0.0]  # finite, with a sum that overflows
    np.testing.assert_array_equal(PassivityController(1e-3).filter(big, big), ref.PassivityController(1e-3).filter(big, big))


def test_joint_state_decoding_with_kept_layouts_equals_the_general_decoder(rng):
    """Payloads of one size with other names, other fields or other counts (``position`` 5 and
    ``velocity`` 0 against the reverse), decoded in turn: each as the general decoder reads it;
    a payload broken after its layout was kept is still refused."""
    names = [("a", "b", "c", "d", "e"), ("a", "b", "c", "d", "f"), ("ab", "b", "c", "d", "e"), ("x",) * 5]
    fields = [{"position": 5}, {"velocity": 5}, {"position": 5, "effort": 5}, {"effort": 5, "velocity": 5}]
    payloads = []
    for k in range(200):
        ns, fs = names[k % len(names)], fields[rng.integers(len(fields))]
        values = {f: rng.normal(size=n) for f, n in fs.items()}
        payloads.append(codec.encode(codec.JOINT_STATE, codec.joint_state(ns, stamp_s=float(rng.uniform(0, 99)), **values)))
    for p in payloads:
        got, want = codec.decode_joint_state(p), codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, p))
        assert got.names == want.names and got.stamp_s == want.stamp_s
        for f in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
            assert getattr(got, f).flags.writeable and getattr(got, f).dtype == np.float64
    codec.decode_joint_state(payloads[0])
    broken = bytearray(payloads[0])
    broken[16] = 0x41  # the frame id's terminator, same size: the kept layout does not apply
    with pytest.raises(CodecError, match="terminator"):
        codec.decode_joint_state(bytes(broken))



def test_kept_layouts_decode_damaged_payloads_as_the_general_decoder(rng):
    """Truncated, padded and bit-flipped command payloads (of layouts just kept): each decoded
    exactly as the general decoder decodes it, or refused wherever it refuses."""
    names = ("Right_Hand_Thumb_Flexion", "Right_Hand_Thumb_Opposition", "Right_Hand_Index_Finger_Distal")
    goods = [codec.JointStateEncoder(ns, fs).encode(2.5, **{f: rng.normal(size=len(ns)) for f in fs})
             for ns in (names, tuple(reversed(names)), ("a", "b"))
             for fs in (("position",), ("position", "velocity", "effort"), ("effort",))]
    payloads = list(goods) + [b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00" + bytes(40)]
    for good in goods:
        payloads += [good[:-k] for k in (1, 4, 8, 9, 13)] + [good + b"\x00" * k for k in (1, 3, 4, 8)]
        payloads += [good[:i] + bytes([good[i] ^ 0xFF]) + good[i + 1:] for i in rng.integers(0, len(good), 12)]
    n_refused = 0
    for data in payloads:
        codec.decode_joint_state(goods[len(data) % len(goods)])  # a layout kept, of some size
        try:
            want = codec.joint_state_arrays(codec.decode(codec.JOINT_STATE, data))
        except CodecError:
            n_refused += 1
            with pytest.raises(CodecError):
                codec.decode_joint_state(data)
            continue
        got = codec.decode_joint_state(data)
        assert (got.names, got.stamp_s) == (want.names, want.stamp_s)
        for f in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
    assert 20 < n_refused < len(payloads) - 9  # both kinds were met

@pytest.mark.parametrize("limits", [ExoLimits(), ExoLimits(torque_max_nm=(0.1, 0.2, 0.3, 0.4, 0.5), velocity_max_rad_s=2.0,
                                                         position_min_rad=-0.1, position_max_rad=(1.0, 1.2, 0.9, 1.1, 1.0))])
def test_exo_guard_is_identical_to_the_vectorised_form(rng, limits):
    """Torques, events and e-stop state on random requests (within, past the limits, -0.0),
    positions inside and beyond the range, runaways and non-finite readings, and resets."""
    fast, slow = ExoGuard(limits), ref.ReferenceExoGuard(limits)
    for k in range(3000):
        req = rng.normal(0.0, 0.3, 5) * rng.choice([0.1, 1.0, 5.0])
        req[rng.random(5) < 0.1] = -0.0
        q, v = rng.uniform(-0.3, 1.4, 5), rng.normal(0.0, 0.5, 5)
        if k % 97 == 0:
            v[rng.integers(5)] = rng.choice([40.0, np.nan, np.inf])
        if k % 89 == 0:
            q[rng.integers(5)] = np.nan
        if k % 13 == 0:
            req[rng.integers(5)] = np.nan
        (tf, ef), (ts, es) = fast.torque_nm(req, q, v, k * 1e-3), slow.torque_nm(req, q, v, k * 1e-3)
        np.testing.assert_array_equal(tf, ts)
        assert np.array_equal(np.signbit(tf), np.signbit(ts)) and tf.dtype == ts.dtype
        assert ef == es and fast.estop.latched == slow.estop.latched
        if fast.estop.latched and k % 5 == 0:
            assert fast.estop.reset(k * 1e-3, "test") == slow.estop.reset(k * 1e-3, "test")
    assert fast.estop.stops == slow.estop.stops > 3 and fast._clip.total == slow._clip.total > 0
    assert fast._range.total == slow._range.total


def test_all_finite_agrees_with_numpy(rng):
    cases = [np.zeros(0), np.zeros(5), rng.normal(size=14), [1e308, 1e308], [np.inf], [0.0, -np.inf], [np.nan, 1.0],
             rng.normal(size=(3, 4)), [1e308, -1e308, np.nan], [[1.0, np.nan]], (1, 2, 3)]
    for x in cases:
        assert all_finite(x) == bool(np.all(np.isfinite(np.asarray(x, dtype=float)))), x
