"""A delayed, lossy stiff wall rendered on 1-DoF finger + exoskeleton ports, simulated at 10x
the controller rate: the independent reference the passivity tests compare against.

Each column is one port with its own inertia, wall stiffness, round-trip delay and packet
loss. Plant (semi-implicit Euler at ``dt / SUBSTEPS``, the controller's torque held over its
``dt``)::

    I qdd = tau_h + tau - b qd,      tau_h = k_h (q_ref(t) - q) - b_h qd   (the operator)

``q_ref`` ramps at 0.5 rad/s to 0.3 rad. The exo sends ``q`` to the hand every ``dt``; the hand
follows it exactly (``q_s``, after the one-way delay, holding the last packet that arrived),
a wall at 0.1 rad pushes back ``F = k (q_s - 0.1)+``, sent back the same way and reflected as
``tau1 = -gain F``. ``e_true`` is the true port energy, ``-sum tau qd dt`` over the substeps.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

DT_S = 1e-3
SUBSTEPS = 10
Q_WALL_RAD = 0.1
#: configured values the sweep scales: port inertia [kg m^2], wall stiffness [N m/rad], gain
INERTIA_KG_M2, K_WALL_NM_RAD, GAIN = 1e-4, 100.0, 0.3
B_NM_S_RAD, K_H_NM_RAD, B_H_NM_S_RAD = 2e-3, 0.5, 0.01


@dataclass
class Trace:
    """(N, P) arrays: positions ``q_rad``, applied torques ``tau_nm``, the wall force the hand
    feels ``f_wall_nm``, the true port energy ``e_true_j`` and the controller's ``e_obs_j``."""

    q_rad: np.ndarray
    tau_nm: np.ndarray
    f_wall_nm: np.ndarray
    e_true_j: np.ndarray
    e_obs_j: np.ndarray


def arrivals(n: int, delay_steps: np.ndarray, loss: np.ndarray, rng) -> np.ndarray:
    """(n, P) index of the newest packet a receiver holds at each step (-1: none yet): sent
    every step, ``delay_steps`` late, each lost with probability ``loss``."""
    p = delay_steps.size
    lost = rng.random((n, p)) < loss
    sent = np.where(lost, -1, np.arange(n)[:, None])
    newest = np.maximum.accumulate(sent, axis=0)
    at = np.arange(n)[:, None] - delay_steps[None, :]
    return np.where(at >= 0, newest[np.clip(at, 0, n - 1), np.arange(p)], -1)


def simulate(controller, inertia_kg_m2, k_wall_nm_rad, gain, delay_ms, loss=0.0, t_s=3.0, seed=0,
             twoport=None, columns=None) -> Trace:
    """Run ``controller`` (``filter(q, f, dt)``, optionally ``applied``) on the ports given
    by the broadcast parameters. ``twoport``: a ``teleop.passivity_twoport.TwoPortChannel``
    guarding the channel (then ``controller`` is unused on the force path, see there).
    ``columns``: simulate only these ports of the broadcast set, with the packet losses they
    have in the whole set (the same numbers as those columns of the whole run)."""
    inertia, k, g, delay, loss = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                                       (inertia_kg_m2, k_wall_nm_rad, gain, delay_ms, loss)))
    inertia, k, g, loss = (a.ravel().copy() for a in (inertia, k, g, loss))
    round_trip = np.rint(np.asarray(delay).ravel() * 1e-3 / DT_S).astype(int)
    n, h = int(round(t_s / DT_S)), DT_S / SUBSTEPS
    rng = np.random.default_rng(seed)
    fwd_delay, back_delay = round_trip // 2, round_trip - round_trip // 2
    to_hand, to_exo = arrivals(n, fwd_delay, loss, rng), arrivals(n, back_delay, loss, rng)
    if columns is not None:
        inertia, k, g, to_hand, to_exo = inertia[columns], k[columns], g[columns], to_hand[:, columns], to_exo[:, columns]
    p = k.size
    cols = np.arange(p)
    q, qd, e_true = np.zeros(p), np.zeros(p), np.zeros(p)
    sent_q, sent_f = np.zeros((n, p)), np.zeros((n, p))
    sent_e_master, sent_e_slave = np.zeros((n, p)), np.zeros((n, p))
    out = Trace(*(np.zeros((n, p)) for _ in range(5)))
    q_s = np.zeros(p)
    for i in range(n):
        sent_q[i] = q  # the encoder sample, sent to the hand now
        if twoport is not None:
            sent_e_master[i] = twoport.master.energy_in_j / g
        j = to_hand[i]
        q_cmd = np.where(j >= 0, sent_q[np.maximum(j, 0), cols], 0.0)
        if twoport is not None:
            e_m = np.where(j >= 0, sent_e_master[np.maximum(j, 0), cols], 0.0)
            q_s = twoport.slave.position(q_cmd, twoport.slave.force, e_m)
        else:
            q_s = q_cmd
        f_wall = k * np.maximum(0.0, q_s - Q_WALL_RAD)
        sent_f[i] = f_wall
        if twoport is not None:
            twoport.slave.observe(q_s, f_wall)
            sent_e_slave[i] = twoport.slave.energy_in_j
        jb = to_exo[i]
        f_recv = np.where(jb >= 0, sent_f[np.maximum(jb, 0), cols], 0.0)
        tau1 = -g * f_recv
        if twoport is not None:
            e_s = np.where(jb >= 0, sent_e_slave[np.maximum(jb, 0), cols], 0.0)
            tau = twoport.master.filter(q, tau1, e_s * g, DT_S)
        else:
            tau = controller.filter(q, tau1, DT_S)
        q_ref = min(0.3, 0.5 * i * DT_S)
        for _ in range(SUBSTEPS):
            tau_h = K_H_NM_RAD * (q_ref - q) - B_H_NM_S_RAD * qd
            qd = qd + h * (tau_h + tau - B_NM_S_RAD * qd) / inertia
            q = q + h * qd
            e_true -= tau * qd * h
        out.q_rad[i], out.tau_nm[i], out.f_wall_nm[i], out.e_true_j[i] = q, tau, f_wall, e_true
        obs = twoport.master if twoport is not None else controller
        out.e_obs_j[i] = getattr(obs, "energy_j", np.zeros(p))
    return out


def n_ports(**kwargs) -> int:
    """How many ports ``simulate(**kwargs)`` runs (the broadcast size of its parameters)."""
    keys = ("inertia_kg_m2", "k_wall_nm_rad", "gain", "delay_ms", "loss")
    return int(np.prod(np.broadcast_shapes(*(np.shape(kwargs[key]) for key in keys if key in kwargs))))


def _simulate_part(make, name: str, columns: np.ndarray, kwargs: dict) -> Trace:
    """``simulate`` of ``columns`` with the controller ``make(name, len(columns))`` returns
    (``(controller, twoport)``): one worker's share of ``simulate_parallel``."""
    controller, twoport = make(name, columns.size)
    return simulate(controller, twoport=twoport, columns=columns, **kwargs)


def simulate_parallel(make, runs, n_parts: int = 2) -> list[Trace]:
    """``simulate(*make(name, P), **kwargs)`` for each ``(name, kwargs)`` of ``runs``, the P
    ports of each cut into ``n_parts`` slices, on two processes (one on a 1-core machine).
    The ports are independent and a slice keeps its packet losses, so each result is the whole
    run's to the last bit (``tests/test_passivity_sweep.py`` checks it); ``make`` must be a
    module-level function."""
    jobs = [(i, cols) for i, (_, kwargs) in enumerate(runs)
            for cols in np.array_split(np.arange(n_ports(**kwargs)), n_parts) if cols.size]
    workers = min(2, os.cpu_count() or 1)
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        traces = list(pool.map(_simulate_part, *zip(*((make, runs[i][0], cols, runs[i][1]) for i, cols in jobs))))
    return [Trace(*(np.concatenate([getattr(t, f) for (j, _), t in zip(jobs, traces) if j == i], axis=1)
                    for f in Trace.__dataclass_fields__)) for i in range(len(runs))]


class ZeroTorque:
    """A do-nothing controller (always zero torque): the transparency tests must fail it."""

    energy_j = 0.0

    def filter(self, q, f, dt_s):
        return np.zeros_like(np.asarray(f, dtype=float))
