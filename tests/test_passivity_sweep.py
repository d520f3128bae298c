"""Acceptance of the passivity layer on a robustness sweep (vectorised: one column per case).

Plant inertia and wall stiffness each 0.25x-4x the configured values (``tests.passivity_plant``),
round-trip delays 0-100 ms, packet loss 0-20 %, 3 s each, plant at 10x the 1 kHz controller
rate. Run ``.venv/bin/python tests/test_passivity_sweep.py`` to print the table of
``docs/teleop.md`` (about 15 s)."""

from __future__ import annotations

import numpy as np
import pytest

from teleop.passivity import PassivityConfig, PassivityController
from teleop.passivity_twoport import TwoPortChannel
from tests.passivity_plant import DT_S, GAIN, INERTIA_KG_M2, K_WALL_NM_RAD, Q_WALL_RAD, ZeroTorque, simulate

SCALES = np.array([0.25, 0.5, 1.0, 2.0, 4.0])
DELAYS_MS = np.array([0.0, 10.0, 30.0, 60.0, 100.0])
LOSSES = np.array([0.0, 0.1, 0.2])
I_S, K_S, D_MS, LOSS = (a.ravel() for a in np.meshgrid(SCALES, SCALES, DELAYS_MS, LOSSES, indexing="ij"))
GRID = dict(inertia_kg_m2=INERTIA_KG_M2 * I_S, k_wall_nm_rad=K_WALL_NM_RAD * K_S, gain=GAIN, delay_ms=D_MS, loss=LOSS)
#: transparency: the finger ends at most this far past the wall (the operator aims 0.2 rad past it) ...
STOP_WITHIN_RAD = 0.02
#: ... and the mean torque of the last second is at least this fraction of the uncontrolled one
TORQUE_FRACTION = 0.9

_RUNS: dict = {}


def run(name: str):
    """``Trace`` of one controller over the whole grid (cached for the module)."""
    if name not in _RUNS:
        n = I_S.size
        if name == "off":
            _RUNS[name] = simulate(PassivityController(DT_S, n, PassivityConfig(enabled=False)), **GRID)
        elif name == "one-port":
            _RUNS[name] = simulate(PassivityController(DT_S, n, PassivityConfig()), **GRID)
        elif name == "two-port":
            _RUNS[name] = simulate(None, twoport=TwoPortChannel(DT_S, n, PassivityConfig()), **GRID)
        elif name == "zero":
            _RUNS[name] = simulate(ZeroTorque(), **GRID)
    return _RUNS[name]


def felt(trace, reference):
    """Per case: (finger past the wall at the end [rad], mean torque over the last second as a
    fraction of ``reference``'s)."""
    past = trace.q_rad[-500:].mean(axis=0) - Q_WALL_RAD
    frac = trace.tau_nm[-1000:].mean(axis=0) / reference.tau_nm[-1000:].mean(axis=0)
    return past, frac


@pytest.mark.parametrize("name", ["one-port", "two-port"])
def test_true_port_energy_stays_above_minus_1mj_over_the_whole_sweep(name):
    e_min = run(name).e_true_j.min(axis=0)
    assert e_min.min() >= -1e-3, (e_min.min(), np.argmin(e_min))


def test_uncontrolled_stiff_delayed_walls_diverge():
    off = run("off")
    stiff_delayed = (K_S >= 1.0) & (D_MS >= 10.0)
    assert np.all(off.e_true_j.min(axis=0)[stiff_delayed] < -0.1)  # each delivered > 100 mJ
    assert np.all(np.ptp(off.q_rad[-500:], axis=0)[stiff_delayed] > 0.05)  # and keeps bouncing


def transparency_cases():
    """Where transparency is asserted: the undelayed walls within the zero-order-hold passivity
    limit ``gain k < 2 b / dt`` (Colgate & Schenkel; ``b`` = 0.012 N m s/rad of plant and
    operator: 24 N m/rad, here the 0.25x and 0.5x walls), up to 10 % loss. Stiffer or delayed
    walls are passive only when rendered softer: the operator pushes through them (see docs)."""
    return (D_MS == 0.0) & (K_S <= 0.5) & (LOSS <= 0.1)


def test_the_operator_still_feels_the_undelayed_walls():
    past, frac = felt(run("one-port"), run("off"))
    cases = transparency_cases()
    assert np.all(past[cases] < STOP_WITHIN_RAD), past[cases]
    assert np.all(frac[cases] >= TORQUE_FRACTION), frac[cases]


def test_a_zero_torque_controller_fails_the_transparency_test():
    past, frac = felt(run("zero"), run("off"))
    cases = transparency_cases()
    assert run("zero").e_true_j.min() == 0.0  # perfectly passive ...
    assert not np.any(past[cases] < STOP_WITHIN_RAD)  # ... and the wall is not felt
    assert not np.any(frac[cases] >= TORQUE_FRACTION)


def table() -> str:
    off, one, two = run("off"), run("one-port"), run("two-port")
    rows = ["| delay | loss | off: min E [J] | one-port: min E [mJ] | past wall [rad], torque fraction (median) "
            "| two-port: min E [mJ] | past wall, torque fraction |", "|---|---|---|---|---|---|---|"]
    for d in DELAYS_MS:
        for loss in LOSSES:
            m = (D_MS == d) & (LOSS == loss)
            cells = [f"{d:.0f} ms", f"{loss:.0%}", f"{off.e_true_j.min(axis=0)[m].min():.2f}"]
            for tr in (one, two):
                past, frac = felt(tr, off)
                cells += [f"{tr.e_true_j.min(axis=0)[m].min() * 1e3:.3f}",
                          f"{np.median(past[m]):.3f}, {np.median(frac[m]):.2f}"]
            rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(f"{I_S.size} cases: inertia and stiffness x {SCALES.tolist()}, delays {DELAYS_MS.tolist()} ms, "
          f"loss {LOSSES.tolist()}; min over inertia and stiffness per row")
    print(table())
