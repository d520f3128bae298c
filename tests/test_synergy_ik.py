"""Self-collision geometry and the synergy-space IK, checked against independent computations:
MuJoCo's own contacts, finite differences, and a general NLP (scipy SLSQP) on the same problem."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import mujoco
import numpy as np
import pytest
from scipy.optimize import minimize

from hardware import svh
from learning.errors import LearningError
from learning.self_collision import SelfCollision
from learning.synergy_ik import FingertipTarget, IKConfig, SynergyIK
from sim_backend import svh_model
from sim_backend.cli import GRASP_TARGET_RAD
from tests.synergy_fixtures import colliding_targets, posture_space

N_TARGETS = 500


@pytest.fixture(scope="module")
def collision():
    return SelfCollision()


@pytest.fixture(scope="module")
def space():
    return posture_space(3)


@pytest.fixture(scope="module")
def ik(space, collision):
    return SynergyIK(space, collision=collision)


def _mujoco_min_distance(q9_rows) -> np.ndarray:
    """Smallest contact distance [m] MuJoCo reports for each row of channel angles (1.0: none)."""
    m = mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    d = mujoco.MjData(m)
    adr = [m.joint(n).qposadr[0] for n in svh.JOINT_FULL_NAMES]
    out = []
    for q9 in np.atleast_2d(q9_rows):
        d.qpos[adr] = svh.coupling_matrix() @ q9
        mujoco.mj_forward(m, d)
        out.append(min((c.dist for c in d.contact[: d.ncon]), default=1.0))
    return np.array(out)


def test_mujoco_checks_exactly_the_self_collision_pairs(collision):
    m = mujoco.MjModel.from_xml_path(str(svh_model.mjcf_path()))
    d = mujoco.MjData(m)
    adr = [m.joint(n).qposadr[0] for n in svh.JOINT_FULL_NAMES]
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(300):
        q9 = rng.uniform(svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)
        d.qpos[adr] = svh.coupling_matrix() @ q9
        mujoco.mj_forward(m, d)
        pairs = {frozenset((m.body(m.geom_bodyid[c.geom1]).name, m.body(m.geom_bodyid[c.geom2]).name))
                 for c in d.contact[: d.ncon]}
        dist = collision.distances(q9)
        ours = {frozenset(collision.pair_links[k]) for k in np.flatnonzero(dist < -1e-6)}
        assert ours <= pairs, f"coal sees penetrations MuJoCo does not: {ours - pairs}"
        assert pairs <= {frozenset(p) for p in svh_model.self_collision_pairs()}
        # depths agree (same capsules and boxes in both)
        for c in d.contact[: d.ncon]:
            key = frozenset((m.body(m.geom_bodyid[c.geom1]).name, m.body(m.geom_bodyid[c.geom2]).name))
            k = [i for i, p in enumerate(collision.pair_links) if frozenset(p) == key]
            assert min(dist[k]) == pytest.approx(c.dist, abs=2e-4)
        seen |= pairs
    assert len(seen) >= 10  # fingers meet fingers, the thumb meets fingers: self-collision is on
    # the case: at full opposition the closing ring finger now meets the thumb
    d.qpos[adr] = svh.coupling_matrix() @ (svh.CHANNEL_UPPER_RAD * np.array([1, 1, 0, 0, 0, 0, 1, 0, 0]))
    mujoco.mj_forward(m, d)
    thumb_ring = [c.dist for c in d.contact[: d.ncon]
                  if {m.body(m.geom_bodyid[g]).name.split("_")[2] for g in (c.geom1, c.geom2)} == {"thumb", "ring"}]
    assert thumb_ring and min(thumb_ring) < -5e-3


def test_excluded_pairs_are_the_ones_joined_by_construction(collision):
    """Every checked pair is > 1 mm apart at q = 0; the two excluded non-adjacent pairs are not."""
    assert collision.distances(np.zeros(svh.N_CHANNELS)).min() > 1e-3
    both = SelfCollision(pairs=svh_model.SELF_COLLISION_EXCLUDED)
    assert np.all(both.distances(np.zeros(svh.N_CHANNELS)) < 1e-3)
    assert collision.n_pairs == len(svh_model.self_collision_pairs()) == 188
    with pytest.raises(LearningError, match="expected 9 finite channel angles"):
        collision.distances(np.zeros(8))
    with pytest.raises(LearningError, match="no collision geometry"):
        SelfCollision(pairs=(("Right_Hand_base_link", "Right_Hand_index_tip"),))


def test_the_cached_evaluation_finds_the_same_near_pairs(collision):
    """A random walk: the lazily re-evaluated near pairs equal a full evaluation's at every step,
    and the motion bound holds on every pair."""
    rng = np.random.default_rng(4)
    cache = collision.new_cache()
    q = 0.5 * svh.CHANNEL_UPPER_RAD
    for _ in range(60):
        q = np.clip(q + rng.normal(0.0, 0.05, 9), 0.0, svh.CHANNEL_UPPER_RAD)
        full_idx, full = collision.evaluate(q, 0.01)
        d_all = collision.distances(q)
        assert np.all(cache.lower_bound_m(collision.q_pin(q), collision._reach) <= d_all + 1e-12)
        idx, dist = collision.evaluate(q, 0.01, cache)
        assert idx.tolist() == full_idx.tolist()
        np.testing.assert_allclose(dist.d_m, full.d_m, atol=1e-12)
        np.testing.assert_allclose(dist.p1_m, full.p1_m, atol=1e-12)


def test_home_and_closing_postures_are_clear(collision):
    assert collision.distances(np.zeros(svh.N_CHANNELS)).min() > 2e-3
    assert collision.distances(GRASP_TARGET_RAD).min() > 1e-3
    assert collision.distances(svh.CHANNEL_UPPER_RAD * [1, 1, 1, 1, 1, 1, 1, 1, 0]).min() < -5e-3  # the fist collides


def test_analytic_distance_jacobian_matches_finite_differences(space, collision):
    for s in colliding_targets(space, collision, 20, seed=5):
        k, d, Ga = collision.jacobian_s(space, s, below_m=0.02)
        Gn = collision.numerical_jacobian_s(space, s)[k]
        assert k.size > 0 and np.abs(Gn).max() > 1e-3
        np.testing.assert_allclose(Ga, Gn, atol=1e-6)
        # and against central differences of the signed distance through MuJoCo's depths is not
        # needed: the same capsules; here the channel chain: ∂d/∂q9 · L = ∂d/∂s
        q9 = space.inverse_transform(s)
        idx, dist = collision.evaluate(q9, 0.02)
        np.testing.assert_allclose(collision.jacobian_q(q9, idx, dist) @ space.jacobian(), Ga, atol=1e-12)


def _slsqp(space, collision, margin_m, s_target, starts):
    """Reference: min ½‖s − s*‖² s.t. d(s) ≥ margin (all pairs), channel limits, from s* and
    from each of ``starts`` (the IK's anchors nearest s*): the best feasible solution."""
    L, mean = space.jacobian(), space.mean_

    def dist(s):
        return collision.distances(space.inverse_transform(s)) - margin_m

    def dist_jac(s):
        k, _, G = collision.jacobian_s(space, s)
        return G

    cons = [{"type": "ineq", "fun": dist, "jac": dist_jac},
            {"type": "ineq", "fun": lambda s: svh.CHANNEL_UPPER_RAD - mean - L @ s, "jac": lambda s: -L},
            {"type": "ineq", "fun": lambda s: mean + L @ s - svh.CHANNEL_LOWER_RAD, "jac": lambda s: L}]
    best, best_err = None, np.inf
    for x0 in [s_target, *starts]:
        r = minimize(lambda s: 0.5 * np.sum((s - s_target) ** 2), x0, jac=lambda s: s - s_target,
                     constraints=cons, method="SLSQP", options={"maxiter": 200, "ftol": 1e-12})
        feasible = dist(r.x).min() >= -1e-6 and space.channel_limits_violation(r.x).max() <= 1e-9
        if feasible and np.linalg.norm(r.x - s_target) < best_err:
            best, best_err = r.x, np.linalg.norm(r.x - s_target)
    return best, best is not None


def _slsqp_many(space, margin_m, targets, starts):
    """``_slsqp`` of each target with its starts, on a ``SelfCollision`` of this process."""
    collision = SelfCollision()
    return [_slsqp(space, collision, margin_m, s_t, near) for s_t, near in zip(targets, starts)]


@pytest.mark.slow
def test_500_colliding_targets_are_corrected_no_worse_than_slsqp(space, collision, ik):
    targets = colliding_targets(space, collision, N_TARGETS, seed=0)
    anchors = ik.anchors()
    starts = [anchors[np.argsort(np.linalg.norm(anchors - s_t, axis=1))[: ik.config.n_restarts]] for s_t in targets]
    # the SLSQP references (nine tenths of the work) in two processes while this one runs the IK
    chunks = np.array_split(np.arange(N_TARGETS), 4)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        refs = [pool.submit(_slsqp_many, space, ik.config.margin_m, targets[c], [starts[i] for i in c]) for c in chunks]
        results = [ik.solve(s) for s in targets]
        refs = [r for f in refs for r in f.result()]
    S = np.array([r.s for r in results])
    assert all(r.converged for r in results), sum(not r.converged for r in results)
    # penetration checked by MuJoCo on the model with the new geometry
    mj = _mujoco_min_distance(space.inverse_transform(S))
    assert mj.min() >= -5e-4, f"MuJoCo sees {-mj.min() * 1e3:.2f} mm of penetration"
    assert space.channel_limits_violation(S).max() <= 1e-9
    before = _mujoco_min_distance(space.inverse_transform(targets))
    assert np.all(before < 0.0)  # the targets really collide, MuJoCo agrees
    ours = np.linalg.norm(S - targets, axis=1)
    assert np.all(ours > 0.0)
    worse = []
    for s_t, e, (ref, feasible) in zip(targets, ours, refs):
        if feasible:
            worse.append(e - np.linalg.norm(ref - s_t))
    assert len(worse) >= 0.95 * N_TARGETS, f"SLSQP found a feasible reference for only {len(worse)}"
    assert max(worse) <= 1e-3, f"IK is {max(worse):.2e} farther than SLSQP"


def test_fingertip_task_reaches_a_reachable_tip_position(space, ik):
    anchors = ik.anchors()
    s_goal = anchors[len(anchors) // 2]
    start = anchors[np.argsort(np.linalg.norm(anchors - s_goal, axis=1))[1]]
    task = FingertipTarget(("index", "thumb"), np.zeros((2, 3)))
    p_goal = task.positions_m(ik, s_goal)
    task = FingertipTarget(("index", "thumb"), p_goal)
    res = ik.solve_task(task, start)
    assert np.linalg.norm(task.positions_m(ik, start) - p_goal) > 5e-3
    assert ik.collision.distances(space.inverse_transform(s_goal)).min() > ik.config.margin_m
    assert res.converged and res.task_error < 1e-4
    np.testing.assert_allclose(task.positions_m(ik, res.s), p_goal, atol=1e-4)


def test_the_optional_box_holds(space, collision):
    ik = SynergyIK(space, IKConfig(use_box=True), collision=collision)
    outside = space.s_max_ + 0.3 * (space.s_max_ - space.s_min_)
    res = ik.solve(outside, s0=ik.anchors()[0])
    assert res.converged
    assert np.all(res.s <= space.s_max_ + 1e-9) and np.all(res.s >= space.s_min_ - 1e-9)
    assert np.any(np.isclose(res.s, space.s_max_, atol=1e-6))  # pressed against the box, not inside


def test_bad_input_is_a_clear_error(space, ik):
    with pytest.raises(LearningError, match="finite synergy"):
        ik.solve(np.full(space.n_components, np.nan))
    with pytest.raises(LearningError, match="fitted"):
        SynergyIK(type(space)())
    with pytest.raises(LearningError, match="activation_m"):
        IKConfig(margin_m=0.02, activation_m=0.01)
    with pytest.raises(LearningError, match="unknown fingers"):
        FingertipTarget(("toe",), np.zeros((1, 3)))
