"""Acceptance of the passivity layer on a robustness sweep (vectorised: one column per case).

Plant inertia and wall stiffness each 0.25x-4x the configured values (``tests.passivity_plant``),
round-trip delays 0-100 ms, packet loss 0-20 %, 3 s each, plant at 10x the 1 kHz controller
rate. Run ``.venv/bin/python tests/test_passivity_sweep.py`` to print the table of
``docs/teleop.md`` (about 1 min on a loaded machine)."""

from __future__ import annotations

import numpy as np
import pytest

from teleop.passivity import P_TRACE_GROWTH, PassivityConfig, PassivityController, PortResponse
from teleop.passivity_twoport import TwoPortChannel
from tests.passivity_plant import (
    DT_S,
    GAIN,
    INERTIA_KG_M2,
    K_WALL_NM_RAD,
    Q_WALL_RAD,
    ZeroTorque,
    simulate,
    simulate_parallel,
)

SCALES = np.array([0.25, 0.5, 1.0, 2.0, 4.0])
DELAYS_MS = np.array([0.0, 10.0, 30.0, 60.0, 100.0])
LOSSES = np.array([0.0, 0.1, 0.2])
I_S, K_S, D_MS, LOSS = (a.ravel() for a in np.meshgrid(SCALES, SCALES, DELAYS_MS, LOSSES, indexing="ij"))
GRID = dict(inertia_kg_m2=INERTIA_KG_M2 * I_S, k_wall_nm_rad=K_WALL_NM_RAD * K_S, gain=GAIN, delay_ms=D_MS, loss=LOSS)
#: transparency on every port: how far past the wall the finger ends (the operator aims 0.2 rad
#: past it) and the fraction of the uncontrolled mean torque it still gets, on the undelayed
#: walls and on the delayed stiff walls, for the one-port and the two-port
UNDELAYED_WITHIN_RAD, UNDELAYED_FRACTION = 0.02, 0.85
DELAYED_WITHIN_RAD, DELAYED_FRACTION = 0.09, 0.3
TWO_PORT_UNDELAYED_WITHIN_RAD, TWO_PORT_UNDELAYED_FRACTION = 0.035, 0.8
TWO_PORT_DELAYED_WITHIN_RAD, TWO_PORT_DELAYED_FRACTION = 0.13, 0.2

_RUNS: dict = {}
#: every controller the sweep runs, the costliest first (their parts share the workers best)
NAMES = ("two-port", "one-port", "one-port, model 1x", "off", "zero")


def make_controller(name: str, n: int):
    """``(controller, twoport)`` of ``name`` on ``n`` ports, as ``simulate`` takes them."""
    if name == "off":
        return PassivityController(DT_S, n, PassivityConfig(enabled=False)), None
    if name == "one-port":
        return PassivityController(DT_S, n, PassivityConfig()), None
    if name == "one-port, model 1x":  # the configured mass of the nominal port, wrong 0.25x-4x
        return PassivityController(DT_S, n, PassivityConfig(port_mass_nm_s_rad=INERTIA_KG_M2 / DT_S)), None
    if name == "two-port":
        return None, TwoPortChannel(DT_S, n, PassivityConfig())
    if name == "zero":
        return ZeroTorque(), None
    raise KeyError(name)


def run(name: str):
    """``Trace`` of one controller over the whole grid (cached for the module; the first call
    runs every controller of ``NAMES``, the grid's columns split over the machine's cores)."""
    if not _RUNS:
        _RUNS.update(zip(NAMES, simulate_parallel(make_controller, [(name, GRID) for name in NAMES])))
    return _RUNS[name]


def felt(trace, reference):
    """Per case: (finger past the wall at the end [rad], mean torque over the last second as a
    fraction of ``reference``'s)."""
    past = trace.q_rad[-500:].mean(axis=0) - Q_WALL_RAD
    frac = trace.tau_nm[-1000:].mean(axis=0) / reference.tau_nm[-1000:].mean(axis=0)
    return past, frac


@pytest.mark.parametrize("name", NAMES)
def test_a_slice_of_the_ports_is_those_columns_of_the_whole_run(name):
    """What lets ``run`` split the grid over processes: the ports are independent and a
    slice keeps its packet losses, so each slice is its columns of the whole run, bit for bit."""
    grid = {key: (v[::23] if np.ndim(v) else v) for key, v in GRID.items()}  # 17 cases: every scale, delay, loss
    controller, twoport = make_controller(name, 17)
    whole = simulate(controller, twoport=twoport, t_s=0.5, **grid)
    for cols in (np.arange(8), np.arange(8, 17)):
        controller, twoport = make_controller(name, cols.size)
        part = simulate(controller, twoport=twoport, t_s=0.5, columns=cols, **grid)
        for field in ("q_rad", "tau_nm", "f_wall_nm", "e_true_j", "e_obs_j"):
            np.testing.assert_array_equal(getattr(part, field), getattr(whole, field)[:, cols], err_msg=field)
    assert np.ptp(whole.q_rad[-1]) > 0 and (name == "zero" or np.abs(whole.tau_nm).max() > 0)  # cases differ


@pytest.mark.parametrize("name", ["one-port", "one-port, model 1x", "two-port"])
def test_true_port_energy_stays_above_minus_1mj_over_the_whole_sweep(name):
    e_min = run(name).e_true_j.min(axis=0)
    assert e_min.min() >= -1e-3, (e_min.min(), np.argmin(e_min))


def channel_energy_j(trace) -> np.ndarray:
    """The channel's true energy (N, P) [J, exo units]: what the exo port absorbed (integrated at
    10 kHz) less what the wall holds, ``gain * F^2 / (2 k)`` (the hand sits at its target)."""
    k = K_WALL_NM_RAD * K_S
    return trace.e_true_j - GAIN * trace.f_wall_nm**2 / (2.0 * k)


def test_the_two_port_channel_is_passive_by_the_true_energies_over_a_delayed_lossy_link():
    """Not the observer's formula: the exo port's energy integrated at 10 kHz and the spring's
    own potential energy. The channel (delay, loss, both PCs) never gives out more than it got,
    on every case of the sweep; without the controller it does on the stiff delayed walls."""
    two, off = run("two-port"), run("off")
    assert channel_energy_j(two).min() >= -1e-3, channel_energy_j(two).min()
    assert np.all(channel_energy_j(off).min(axis=0)[(K_S >= 1.0) & (D_MS >= 10.0)] < -0.1)
    # the exo side's observer books exactly the energy of the plant up to the sample before
    np.testing.assert_allclose(two.e_obs_j[1:], two.e_true_j[:-1], rtol=0, atol=1e-9)


def test_uncontrolled_stiff_delayed_walls_diverge():
    off = run("off")
    stiff_delayed = (K_S >= 1.0) & (D_MS >= 10.0)
    assert np.all(off.e_true_j.min(axis=0)[stiff_delayed] < -0.1)  # each delivered > 100 mJ
    assert np.all(np.ptp(off.q_rad[-500:], axis=0)[stiff_delayed] > 0.05)  # and keeps bouncing


UNDELAYED = D_MS == 0.0
STIFF_DELAYED = (K_S >= 1.0) & (D_MS >= 10.0)


@pytest.mark.parametrize("name, undelayed, delayed", [
    ("one-port", (UNDELAYED_WITHIN_RAD, UNDELAYED_FRACTION), (DELAYED_WITHIN_RAD, DELAYED_FRACTION)),
    ("two-port", (TWO_PORT_UNDELAYED_WITHIN_RAD, TWO_PORT_UNDELAYED_FRACTION),
     (TWO_PORT_DELAYED_WITHIN_RAD, TWO_PORT_DELAYED_FRACTION))])
def test_the_operator_still_feels_the_walls(name, undelayed, delayed):
    past, frac = felt(run(name), run("off"))
    for cases, (within, fraction) in ((UNDELAYED, undelayed), (STIFF_DELAYED, delayed)):
        assert np.all(past[cases] < within), past[cases].max()
        assert np.all(frac[cases] >= fraction), frac[cases].min()


def test_a_zero_torque_controller_fails_the_transparency_test():
    past, frac = felt(run("zero"), run("off"))
    assert run("zero").e_true_j.min() == 0.0  # perfectly passive ...
    loosest = (max(UNDELAYED_WITHIN_RAD, TWO_PORT_UNDELAYED_WITHIN_RAD), min(UNDELAYED_FRACTION, TWO_PORT_UNDELAYED_FRACTION),
               max(DELAYED_WITHIN_RAD, TWO_PORT_DELAYED_WITHIN_RAD), min(DELAYED_FRACTION, TWO_PORT_DELAYED_FRACTION))
    for cases, within, fraction in ((UNDELAYED, *loosest[:2]), (STIFF_DELAYED, *loosest[2:])):
        assert not np.any(past[cases] < within)  # ... and no wall is felt
        assert not np.any(frac[cases] >= fraction)


def test_a_port_at_rest_does_not_wind_up_its_identification():
    """A port held still for 20 s (no excitation): the RLS covariance stays within
    ``P_TRACE_GROWTH`` of its initial trace (with forgetting 0.99 it would grow 1e87-fold),
    and the first motion after it leaves the fit sane."""
    r = PortResponse(1, kappa_floor=0.0, kappa0=200.0)
    trace0 = np.trace(r.p[0])
    for _ in range(20000):
        r.update(np.zeros(1), np.full(1, -0.06))
    assert np.trace(r.p[0]) <= P_TRACE_GROWTH * trace0 * (1 + 1e-12)
    r.update(np.array([0.3]), np.array([-0.1]))
    assert np.all(np.abs(r.theta) < 1e3), r.theta


@pytest.mark.slow
def test_walls_held_for_20s_stay_passive_and_felt():
    """Long runs (20 s; the 100 ms, 20 % loss walls, stiffness >= 1x, every inertia): before the
    covariance bound the 1x port on the 4x wall delivered -5.8 mJ at 13.9 s and let the finger
    through; now both controllers stay above -1 mJ and the finger stays near where it was at 3 s."""
    i_s, k_s = (a.ravel() for a in np.meshgrid(SCALES[::2], [1.0, 4.0], indexing="ij"))
    grid = dict(inertia_kg_m2=INERTIA_KG_M2 * i_s, k_wall_nm_rad=K_WALL_NM_RAD * k_s, gain=GAIN, delay_ms=100.0,
                loss=0.2, t_s=20.0)
    single = dict(inertia_kg_m2=INERTIA_KG_M2, k_wall_nm_rad=4 * K_WALL_NM_RAD, gain=GAIN, delay_ms=100.0, loss=0.2,
                  t_s=16.0)
    # three whole runs over two processes (6 ports: slicing them would only repeat the plant's per-step cost)
    two_grid, one_grid, one = simulate_parallel(make_controller, [("two-port", grid), ("one-port", grid),
                                                                  ("one-port", single)], n_parts=1)
    assert one.e_true_j.min() >= -1e-3
    # both creep a little (measured at most 0.03 rad in 17 s: with a budget near 0, force
    # reduction's cautious prediction holds a little less than the operator pushes)
    for tr, creep_rad in ((one_grid, 0.04), (two_grid, 0.04)):
        assert tr.e_true_j.min() >= -1e-3, tr.e_true_j.min()
        at_3s, at_20s = (tr.q_rad[t - 500:t].mean(axis=0) - Q_WALL_RAD for t in (3000, 20000))
        assert np.all(at_20s < 0.15) and np.all(at_20s - at_3s < creep_rad), (at_3s, at_20s)


def table() -> str:
    """Markdown: per delay and loss the lowest true port energy over all inertias and
    stiffnesses, then the transparency (worst case over stiffness and loss) per inertia."""
    off = run("off")
    names = ("one-port", "one-port, model 1x", "two-port")
    rows = ["| delay | loss | off [J] | " + " | ".join(f"{n} [mJ]" for n in names) + " |", "|---|---|---" + "|---" * 3 + "|"]
    for d in DELAYS_MS:
        for loss in LOSSES:
            m = (D_MS == d) & (LOSS == loss)
            cells = [f"{d:.0f} ms", f"{loss:.0%}", f"{off.e_true_j.min(axis=0)[m].min():.2f}"]
            cells += [f"{run(n).e_true_j.min(axis=0)[m].min() * 1e3:+.4f}" for n in names]
            rows.append("| " + " | ".join(cells) + " |")
    rows += ["", "| controller | inertia | " + " | ".join(f"{d:.0f} ms" for d in DELAYS_MS) + " |",
             "|---|---" + "|---" * DELAYS_MS.size + "|"]
    for name in ("one-port", "two-port"):
        past, frac = felt(run(name), off)
        for i in SCALES:
            cells = [name, f"{i}x"]
            for d in DELAYS_MS:
                m = (I_S == i) & (D_MS == d) & ((K_S >= 1.0) | (d == 0.0))
                cells.append(f"{past[m].max():.3f} rad, {frac[m].min():.2f}")
            rows.append("| " + " | ".join(cells) + " |")
    chan = channel_energy_j(run("two-port")).min()
    return "\n".join(rows) + f"\n\nlowest true channel energy of the two-port: {chan * 1e3:+.4f} mJ"


if __name__ == "__main__":
    print(f"{I_S.size} cases: inertia and stiffness x {SCALES.tolist()}, delays {DELAYS_MS.tolist()} ms, "
          f"loss {LOSSES.tolist()}; min over inertia and stiffness per row")
    print(table())
