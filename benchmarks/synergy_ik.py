"""Synergy-space IK timings: QP time per iteration and the whole IK per grasp.

Usage: ``.venv/bin/python benchmarks/synergy_ik.py [--targets 200] [--l 3]``.
The synergy space is fit on the Feix + open postures (nominal joint mapping, as in the
tests); targets are self-colliding synergies from its box (fixed seed). Prints medians and
95th percentiles of: the QP solve per iteration (qpsolvers + daqp), one evaluation of all
pair distances (pinocchio + coal), one constraint Jacobian (witness points), and the whole
``SynergyIK.solve`` per target (wall and thread CPU time: on a loaded machine the wall time
includes waiting for a core), plus iterations and restarts. Aims: QP ≤ 50 µs per
iteration, whole IK ≤ 5 ms per grasp. The machine is shared: numbers move with its load.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from learning.self_collision import SelfCollision  # noqa: E402
from learning.synergy_ik import SynergyIK  # noqa: E402
from tests.synergy_fixtures import colliding_targets, posture_space  # noqa: E402


def _stats(name: str, seconds, unit: str = "us") -> None:
    x = np.asarray(seconds) * (1e6 if unit == "us" else 1e3)
    print(f"{name:<38}{np.median(x):>10.1f}{np.percentile(x, 95):>10.1f}  {unit}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--targets", type=int, default=200, help="self-colliding targets (default 200)")
    parser.add_argument("--l", type=int, default=3, help="synergies (default 3)")
    args = parser.parse_args()
    space, collision = posture_space(args.l), SelfCollision()
    ik = SynergyIK(space, collision=collision)
    ik.anchors()  # built once per solver, not per grasp
    targets = colliding_targets(space, collision, args.targets, seed=1)
    print(f"{collision.n_pairs} checked pairs, l = {args.l}, {len(targets)} targets")
    t_dist, t_jac = [], []
    for s in targets[:50]:
        q9 = space.inverse_transform(s)
        t0 = time.perf_counter()
        collision.distances(q9)
        t_dist.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        collision.jacobian_s(space, s, below_m=ik.config.activation_m)
        t_jac.append(time.perf_counter() - t0)
    results, wall, cpu = [], [], []
    for s in targets:
        t0, c0 = time.perf_counter(), time.thread_time()
        results.append(ik.solve(s))
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    qp_per_iter = [r.qp_time_s / r.total_iterations for r in results]
    print(f"{'':<38}{'median':>10}{'p95':>10}")
    _stats("QP per iteration (qpsolvers+daqp)", qp_per_iter)
    _stats("all pair distances (coal)", t_dist)
    _stats("distances + constraint Jacobian", t_jac)
    _stats("whole IK per grasp (wall)", wall, unit="ms")
    _stats("whole IK per grasp (thread CPU time)", cpu, unit="ms")
    first = [c for c, r in zip(cpu, results) if r.restarts == 0]
    if first:
        _stats("  CPU, solved without restart", first, unit="ms")
    print(f"per iteration, CPU: {np.sum(cpu) / np.sum([r.total_iterations for r in results]) * 1e6:.0f} us "
          "(mean over every run, restarts included)")
    its = np.array([r.iterations for r in results])
    print(f"iterations: median {np.median(its):.0f}, max {its.max()}; restarts used by "
          f"{sum(r.restarts > 0 for r in results)}/{len(results)}; converged {sum(r.converged for r in results)}/{len(results)}; "
          f"min distance {min(r.min_distance_m for r in results) * 1e3:.3f} mm")


if __name__ == "__main__":
    main()
