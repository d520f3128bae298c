"""SimHand: the SVH's position-current cascade in MuJoCo behind the HandDriver interface."""

import numpy as np
import pytest

from hardware import DriverStateError, HandCommand, InvalidCommandError, SimClock, svh
from hardware.registry import open_hand_driver
from sim_backend.cli import GRASP_TARGET_RAD, GRASP_X_M, GRASP_Z_M, PALM_DOWN_R, PALM_FACE_Y_M
from sim_backend.errors import SimError
from sim_backend.objects import make_sphere
from sim_backend.scene import OBJECT_BODY, SceneConfig, palm_down_quat_wxyz
from sim_backend.sim_hand import SimHand, SimHandConfig

LIMIT = svh.CURRENT_LIMIT_A


def _hand_over_sphere(with_object: bool = True) -> SimHand:
    """Palm down, the sphere (r 35 mm) just under the palm, fingers open, ready."""
    r = 0.035
    centre = np.array([0.0, 0.0, SceneConfig().table_top_z_m + r])
    wrist = centre - PALM_DOWN_R @ np.array([GRASP_X_M, PALM_FACE_Y_M + r + 0.002, GRASP_Z_M])
    cfg = SimHandConfig(scene=SceneConfig(wrist_pos_m=tuple(wrist), wrist_quat_wxyz=palm_down_quat_wxyz()))
    hand = SimHand(cfg, obj=make_sphere(radius_m=r) if with_object else None)
    hand.connect()
    hand.home()
    return hand


def _close(hand: SimHand, targets: np.ndarray, seconds: float) -> float:
    """Ramp to ``targets`` over half of ``seconds``, hold; returns max |current| / limit seen."""
    worst = 0.0
    n = int(round(seconds / 0.01))
    for k in range(n):
        hand.write(HandCommand(targets * min(1.0, 2.0 * (k + 1) / n)))
        hand.advance(0.01)
        worst = max(worst, float(np.max(np.abs(hand.read().channel_current_a) / LIMIT)))
    return worst


def _channels_touching(hand: SimHand, other: str = "object") -> set[int]:
    """Channels whose links (or links downstream of them) touch the object (``other`` =
    "object") or another link of the hand (``other`` = "hand": self-contact)."""
    m, d = hand.model, hand.data
    obj = m.body(OBJECT_BODY).id
    root = m.body("Right_Hand_base_link").id
    coupling = svh.coupling_matrix()
    touching = set()
    for c in d.contact[: d.ncon]:
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if other == "object":
            if obj not in (b1, b2):
                continue
            bodies = [b2 if b1 == obj else b1]
        else:
            if m.body_rootid[b1] != m.body_rootid[root] or m.body_rootid[b2] != m.body_rootid[root]:
                continue
            bodies = [b1, b2]
        for b in bodies:
            while b > 0:  # every joint on the path to the root carries this contact
                if m.body_jntnum[b] and m.jnt_type[m.body_jntadr[b]] == 3:  # hinge
                    name = m.joint(m.body_jntadr[b]).name
                    row = svh.JOINT_FULL_NAMES.index(name)
                    touching.add(int(np.flatnonzero(coupling[row])[0]))
                b = m.body_parentid[b]
    return touching


def test_lifecycle_errors():
    hand = SimHand()
    with pytest.raises(DriverStateError, match="connect"):
        hand.read()
    with pytest.raises(DriverStateError):
        hand.write(HandCommand(np.zeros(9)))
    with pytest.raises(DriverStateError):
        hand.advance(0.01)
    hand.connect()
    with pytest.raises(DriverStateError, match="home"):
        hand.read()
    hand.home()
    assert hand.read().channel_position_rad.shape == (9,)
    hand.disconnect()
    with pytest.raises(DriverStateError):
        hand.read()
    with pytest.raises(SimError, match="connect"):
        hand.wrist_pose()


def test_registry_opens_the_sim_hand():
    assert isinstance(open_hand_driver("sim"), SimHand)


def test_bad_targets_raise_and_out_of_range_ones_are_clipped_and_reported():
    hand = SimHand(clock=SimClock(3.0))
    with hand:
        hand.home()
        for bad, what in (([np.nan] + [0.0] * 8, "NaN"), ([np.inf] + [0.0] * 8, "NaN or infinite"),
                          ([0.0] * 8, "expected 9")):
            with pytest.raises(InvalidCommandError, match=what):
                hand.write(HandCommand(np.array(bad)))
        target = svh.CHANNEL_UPPER_RAD * 0.5
        target[2], target[4] = 5.0, -1.0
        applied = hand.write(HandCommand(target))
        assert applied.clipped.tolist() == [i in (2, 4) for i in range(9)]
        assert applied.values[2] == svh.CHANNEL_UPPER_RAD[2] and applied.values[4] == 0.0
        assert applied.stamp_s == 3.0 and hand.n_clipped_commands == 1
        hand.advance(1.5)
        q = hand.read().channel_position_rad
        np.testing.assert_allclose(q, applied.values, atol=0.03)


def test_free_air_reaches_targets_with_currents_near_zero_and_torques_from_currents():
    hand = _hand_over_sphere(with_object=False)
    worst = _close(hand, GRASP_TARGET_RAD, 2.0)
    s = hand.read()
    np.testing.assert_allclose(s.channel_position_rad, GRASP_TARGET_RAD, atol=0.02)
    assert np.all(np.abs(s.channel_current_a) < 0.15 * LIMIT), s.channel_current_a / LIMIT
    assert worst <= 1.0 + 1e-12
    kt = np.asarray(hand.config.torque_constant_nm_per_a)
    np.testing.assert_allclose(s.channel_torque_nm, kt * s.channel_current_a)
    # the torque MuJoCo applied on each master joint is k_t × current
    dof = [hand.model.joint(n).dofadr[0] for n in svh.CHANNEL_FULL_NAMES]
    np.testing.assert_allclose(hand.data.qfrc_actuator[dof], kt * s.channel_current_a, atol=1e-12)
    np.testing.assert_allclose(s.joint_position_rad, svh.coupling_matrix() @ s.channel_position_rad, atol=1e-3)


def test_closing_on_a_sphere_saturates_the_blocked_channels_and_removing_it_frees_them():
    hand = _hand_over_sphere()
    worst = _close(hand, GRASP_TARGET_RAD, 2.0)
    s = hand.read()
    assert worst <= 1.0 + 1e-12, "a current exceeded its limit"
    blocked = np.abs(GRASP_TARGET_RAD - s.channel_position_rad) > 0.05
    assert blocked.sum() >= 3, s.channel_position_rad
    touching = _channels_touching(hand)
    assert len(set(np.flatnonzero(blocked).tolist()) & touching) >= 2, "the sphere blocks fewer than 2 channels"
    fingers = _channels_touching(hand, "hand")  # a finger pressed by a finger on the sphere
    for c in np.flatnonzero(blocked):
        assert c in touching | fingers, f"{svh.CHANNEL_NAMES[c]} is blocked without touching the sphere or a finger"
        assert abs(s.channel_current_a[c]) >= 0.95 * LIMIT[c], (svh.CHANNEL_NAMES[c], s.channel_current_a[c])
    mimic_err = np.abs(s.joint_position_rad - svh.coupling_matrix() @ s.channel_position_rad).max()
    assert mimic_err < 1e-3, f"couplings slip under contact load by {mimic_err:.2e} rad"

    hand.place_object((0.6, 0.6, 0.05))  # out of reach, on the floor
    hand.advance(1.5)
    s = hand.read()
    np.testing.assert_allclose(s.channel_position_rad, GRASP_TARGET_RAD, atol=0.02)
    assert np.all(np.abs(s.channel_current_a) < 0.15 * LIMIT)
    assert hand.n_warnings == 0


def test_advance_keeps_the_remainder_of_partial_steps():
    hand = SimHand()
    with hand:
        hand.home()
        hand.advance(0.0004)
        assert hand.data.time == 0.0
        hand.advance(0.0007)
        assert hand.data.time == pytest.approx(0.001)
        with pytest.raises(SimError, match="dt_s"):
            hand.advance(-1.0)


def test_wrist_follows_the_commanded_pose():
    hand = SimHand()
    with hand:
        hand.home()
        p0, q0 = hand.wrist_pose()
        hand.set_wrist_pose(p0 + [0.02, -0.01, 0.03], q0)
        hand.advance(0.5)
        np.testing.assert_allclose(hand.wrist_pose()[0], p0 + [0.02, -0.01, 0.03], atol=2e-3)
        with pytest.raises(InvalidCommandError):
            hand.set_wrist_pose([0.0, np.nan, 0.0], q0)
        with pytest.raises(InvalidCommandError, match="zero norm"):
            hand.set_wrist_pose(p0, [0, 0, 0, 0])
        with pytest.raises(SimError, match="no object"):
            hand.object_pose()


def test_config_from_toml(tmp_path):
    path = tmp_path / "hand.toml"
    path.write_text("kd_a_s_per_rad = [0.2, 0.2, 0.1, 0.3, 0.1, 0.2, 0.3, 0.3, 0.2]\n"
                    "[scene]\ntable_top_z_m = 0.7\nobject_xy_m = [0.05, 0.0]\n")
    cfg = SimHandConfig.from_toml(path)
    assert cfg.kd_a_s_per_rad[0] == 0.2 and cfg.scene.table_top_z_m == 0.7 and cfg.scene.object_xy_m == (0.05, 0.0)
    path.write_text("kp = 3\n")
    with pytest.raises(SimError, match=r"SimHandConfig: unknown keys \[.kp.\]"):
        SimHandConfig.from_toml(path)
    with pytest.raises(SimError, match="9 finite values"):
        SimHandConfig(current_limit_a=(1.0,) * 8)


def test_smoke_command_lifts_the_sphere(capsys):
    from exograsp.cli import main

    assert main(["sim", "smoke", "--seconds", "3"]) == 0
    out = capsys.readouterr().out
    assert "held" in out and "real-time factor" in out and "Thumb_Flexion" in out


@pytest.mark.slow
def test_smoke_grasp_lifts_the_glass_without_warnings():
    from sim_backend.cli import smoke_grasp

    r = smoke_grasp("glass", 3.0)
    assert r.lift_m > 0.07 and r.n_warnings == 0
    assert np.all(np.abs(r.state.channel_current_a) <= LIMIT + 1e-12)


def test_smoke_command_rejects_unknown_objects_and_too_short_runs(capsys):
    from exograsp.cli import main

    assert main(["sim", "smoke", "--object", "cube"]) == 2
    assert "valid names: sphere, glass" in capsys.readouterr().err
    assert main(["sim", "smoke", "--seconds", "0.2"]) == 2
    assert "at least 1" in capsys.readouterr().err


def test_lockstep_runs_are_deterministic(rng):
    targets = [rng.uniform(svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD) for _ in range(5)]
    finals = []
    for _ in range(2):
        hand = _hand_over_sphere()
        for t in targets:
            hand.write(HandCommand(t))
            hand.advance(0.1)
        s = hand.read()
        finals.append(np.concatenate([s.joint_position_rad, s.channel_current_a, hand.object_pose()[0]]))
    np.testing.assert_array_equal(finals[0], finals[1])


def test_smoke_grasp_with_open_targets_lifts_nothing():
    from sim_backend.cli import smoke_grasp

    r = smoke_grasp(make_sphere(), 2.0, targets_rad=np.zeros(9))
    assert abs(r.lift_m) < 0.01 and np.all(r.targets_rad == 0.0)
