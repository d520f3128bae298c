"""Passivity observer/controller: exact bookkeeping on every path against a plant simulated at
10x the controller rate, the controller's law, the identified port response and the two-port
channel. The robustness sweep and the transparency acceptance are in test_passivity_sweep.py."""

from __future__ import annotations

import numpy as np
import pytest

from teleop.errors import TeleopConfigError
from teleop.passivity import PassivityConfig, PassivityController, PortResponse, damping_cap_nm_s_rad
from teleop.passivity_twoport import SlavePort, TwoPortChannel
from tests.passivity_plant import DT_S, simulate

SUB = 10
I_KG_M2, B_NM_S_RAD = 1e-4, 2e-3


def plant_run(schedule, n=400, limit_nm=0.15, seed=0):
    """A 1-DoF port (inertia + damping + an operator spring towards a moving target) at 10 kHz.
    ``schedule(i, pc, q)`` returns the torque the *actuator really applies* on step ``i`` and
    tells ``pc`` whatever the node would; the actuator clips to ``limit_nm`` (a saturated
    driver). Returns the observed energy after each sample and the true energy until it."""
    rng = np.random.default_rng(seed)
    pc = PassivityController(DT_S, 1, PassivityConfig(torque_limit_nm=1.0))
    q, qd, e_true = 0.0, 0.0, 0.0
    obs, true = [], []
    target = np.cumsum(rng.normal(0, 0.02, n))
    for i in range(n):
        tau = schedule(i, pc, np.array([q]))
        applied = float(np.clip(tau, -limit_nm, limit_nm))
        if applied != tau:
            pc.applied([applied])  # the driver reports the clipped torque
        obs.append(pc.energy_j[0])
        true.append(e_true)
        for _ in range(SUB):
            qd += DT_S / SUB * (0.5 * (target[i] - q) - B_NM_S_RAD * qd + applied) / I_KG_M2
            q += DT_S / SUB * qd
            e_true -= applied * qd * DT_S / SUB
    return np.array(obs), np.array(true)


def _every_path(tell_controller: bool):
    rng = np.random.default_rng(1)
    commands = rng.normal(0, 0.3, 400)

    def schedule(i, pc, q):
        if i in (100, 101):  # refused input: a non-finite command, zero torque
            with pytest.raises(TeleopConfigError, match="finite"):
                pc.filter(q, [np.nan]) if tell_controller else pc.filter([np.nan], [np.nan])
            if tell_controller:
                pc.applied([0.0])
            return 0.0
        if 200 <= i < 230:  # stale command: the node observes and applies zero
            if tell_controller:
                pc.observe(q)
                pc.applied([0.0])
            return 0.0
        if i == 300:  # restart: the driver reconnects with zero torque
            pc.reset()
        return float(pc.filter(q, [commands[i]])[0])

    return plant_run(schedule)


def test_observer_equals_the_true_energy_on_refused_stale_restart_and_saturated_paths():
    obs, true = _every_path(tell_controller=True)
    # the observer books a step at the next sample, so obs[i] covers everything up to sample i
    before = slice(0, 300)
    assert np.max(np.abs(obs[before] - true[before])) < 1e-12, np.max(np.abs(obs[before] - true[before]))
    after = slice(301, 400)  # after the restart it counts from zero
    assert np.max(np.abs(obs[after] - (true[after] - true[300]))) < 1e-12
    assert np.ptp(true) > 1e-3  # the torques did real work (not a trivially zero test)


def test_observer_without_the_applied_torque_books_the_wrong_energy():
    """The same run when the node does not tell the controller what it applied: the held
    torque is wrong after the refusal, during the stale phase and while saturated."""
    obs, true = _every_path(tell_controller=False)
    assert np.max(np.abs(obs[:300] - true[:300])) > 1e-4


def test_energy_bounded_command_spends_at_most_the_budget():
    pc = PassivityController(DT_S, 1, PassivityConfig(port_mass_nm_s_rad=0.1, initial_mass_nm_s_rad=0.1))
    pc.filter([0.0], [0.0])
    pc.filter([0.5e-3], [-0.02])  # v = 0.5 rad/s, resisting: absorbs energy
    pc.filter([1.0e-3], [-0.02])
    assert pc.energy_j[0] == pytest.approx(0.02 * 0.5e-3)  # booked: the held -0.02 N m over 0.5 mrad
    tau = pc.filter([1.5e-3], [0.3])[0]  # wants to push along v: 1.5e-4 J, far more than stored
    s, budget, v = pc.force_scale[0], pc.budget_j[0], pc.velocity_rad_s[0]
    assert 0.0 <= s < 1.0 and pc.reduced[0] and pc.alpha[0] == 0.0
    assert tau == pytest.approx(s * 0.3)

    def predicted(tau_nm):  # the energy left after the step as the controller predicts it
        theta, phi = pc.response.theta[0], pc.response.phi[0]  # v(n+1) = theta . phi, phi[2] = tau(n)
        rest = theta @ phi - theta[2] * phi[2]
        return budget - DT_S * tau_nm * (rest + 0.5 * pc.kappa[0] * tau_nm)

    assert predicted(tau) >= -1e-15  # the chosen factor keeps the prediction >= 0 ...
    assert predicted((s + 1 / 32) * 0.3) < 0.0  # ... and is the largest on the grid that does
    free = PassivityController(DT_S, 1, PassivityConfig(enabled=False))
    free.filter([0.0], [0.3])
    assert free.filter([1e-3], [0.3])[0] == 0.3  # disabled: untouched, still observed
    assert free.energy_j[0] == pytest.approx(-0.3e-3)


def test_deficit_is_damped_within_the_cap():
    """A deficit (here planted by an unbudgeted push) is dissipated by Hannaford & Ryu's damper
    alpha = -W / (dt v^2), capped at half the identified port mass."""
    pc = PassivityController(DT_S, 1, PassivityConfig(enabled=False))
    pc.filter([0.0], [0.3])
    pc.filter([1e-3], [0.3])  # the port delivered 0.3 mJ: W = -0.3 mJ
    on = PassivityController(DT_S, 1, PassivityConfig(port_mass_nm_s_rad=0.1, initial_mass_nm_s_rad=0.1))
    on.observer, on.response = pc.observer, on.response
    tau = on.control(np.array([0.0]), on.budget_j, DT_S)[0]
    assert on.budget_j[0] == pytest.approx(-0.3e-3)
    assert on.alpha[0] == pytest.approx(0.05)  # -W / (dt v^2) = 0.3 would exceed 0.5 M = 0.05
    assert tau == pytest.approx(-0.05 * 1.0)


def test_credit_is_capped():
    pc = PassivityController(DT_S, 1, PassivityConfig(credit_limit_j=1e-4, enabled=False))
    q = 0.0
    pc.filter([q], [-0.2])
    for _ in range(20):  # resisting 0.2 N m over 1 mrad per step: 0.2 mJ per step absorbed
        q += 1e-3
        pc.filter([q], [-0.2])
    assert pc.energy_j[0] == pytest.approx(20 * 0.2e-3)
    assert pc.budget_j[0] == pytest.approx(1e-4)
    assert pc.forfeited_j[0] == pytest.approx(pc.energy_j[0] - 1e-4)


def test_port_response_is_identified_from_the_plant():
    """On the 10x plant the ARX fit's response to this step's torque, 2 theta[2], is the port's
    1/M = dt/I within 15 % (measured 0.95, 1.06, 1.09 for 2.5e-5, 1e-4, 4e-4 kg m^2) after 3 s,
    with no configured model; the kappa the controller uses is never below it (it relaxes from
    the cautious start), and a configured lighter mass raises it, never lowers it."""
    for inertia in (2.5e-5, 1e-4, 4e-4):
        pc = PassivityController(DT_S, 1, PassivityConfig())
        simulate(pc, inertia, 100.0, 0.3, 0.0, t_s=3.0)
        fit = 2.0 * pc.response.theta[0, 2]
        assert fit * inertia / DT_S == pytest.approx(1.0, abs=0.15), (inertia, fit)
        assert pc.kappa[0] >= fit
    r = PortResponse(1, kappa_floor=50.0, kappa0=1.0)
    assert r.kappa[0] == 50.0
    r.update(np.array([0.0]), np.array([0.0]))
    assert r.kappa[0] == 50.0


def test_two_port_channel_is_passive_and_covers_loss():
    tp = TwoPortChannel(DT_S, 3, PassivityConfig())
    tr = simulate(None, 1e-4, [100.0, 400.0, 400.0], 0.3, [0.0, 30.0, 100.0], [0.0, 0.2, 0.2], twoport=tp)
    m, s = tp.master, tp.slave
    e_in = m.pc.observer.energy_in_j + s._energy_in_j
    e_out = m.pc.observer.energy_out_j + s.energy_out_j
    assert np.all(e_out <= e_in * 3 * 1.0 + 1e-3 / 0.3)  # what left the channel, scaled, is covered
    assert tr.e_true_j.min() >= -1e-3
    # the hand's PC: a step into a loaded wall without budget is held back, a step out is free
    sp = SlavePort(1)
    sp.observe([0.0], [1.0])
    assert sp.position([0.01], [1.0], [0.0])[0] == 0.0 and sp.limited[0]
    assert sp.position([-0.01], [1.0], [0.0])[0] == -0.01
    assert sp.position([0.01], [1.0], [0.004])[0] == pytest.approx(0.004)  # 4 mJ buys 4 mrad at 1 N


def test_damping_cap_is_the_discrete_port_mass():
    assert damping_cap_nm_s_rad([1.0], 1e-4, 1e-3) == pytest.approx(0.1)
    j, inertia = np.array([0.6, 0.4, 0.8]), np.array([3e-5, 1e-5, 2e-5])
    assert damping_cap_nm_s_rad(j, inertia, DT_S) == pytest.approx(1.0 / np.sum(j**2 * DT_S / inertia))
    with pytest.raises(TeleopConfigError, match="inertias > 0"):
        damping_cap_nm_s_rad([1.0], 0.0, 1e-3)


def test_bad_input_is_rejected_with_clear_errors(tmp_path):
    with pytest.raises(TeleopConfigError, match="dt_s"):
        PassivityController(0.0)
    with pytest.raises(TeleopConfigError, match="credit_limit_j"):
        PassivityConfig(credit_limit_j=-1.0)
    with pytest.raises(TeleopConfigError, match="unknown keys"):
        PassivityConfig.from_dict({"gate": 1})
    pc = PassivityController(DT_S, 5)
    with pytest.raises(TeleopConfigError, match="5 finite numbers"):
        pc.filter(np.zeros(4), np.zeros(5))
    with pytest.raises(TeleopConfigError, match="5 finite numbers"):
        pc.filter(np.zeros(5), [0, 0, np.nan, 0, 0])
    with pytest.raises(TeleopConfigError, match="expected 1 or 5 values, got 2"):
        PassivityController(DT_S, 5, PassivityConfig(port_mass_nm_s_rad=(0.1, 0.2)))
    path = tmp_path / "teleop.toml"
    path.write_text("[passivity]\ncredit_limit_j = 0.01\nport_mass_nm_s_rad = [0.1, 0.1, 0.1, 0.1, 0.1]\n")
    assert PassivityConfig.from_toml(path).credit_limit_j == 0.01
