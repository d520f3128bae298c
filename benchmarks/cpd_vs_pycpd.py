"""Non-rigid CPD: ours at its defaults against pycpd, on the same glass-like pairs in metres.

Each pair: the canonical glass cloud onto a generated training glass, both farthest-point
thinned to ``--points`` (2,000), in metres, as a user would pass them. Ours:
``NonRigidCPD(beta=0.05, lam=2, w=0)`` with every other argument at its default (the kernel form
is chosen automatically: truncated and sparse at this width); pycpd:
``DeformableRegistration(alpha=2, beta=0.05, w=0, tolerance=1e-6, max_iterations=150)``. Both on
one BLAS thread (multi-threaded OpenBLAS is several times slower on this shared 2-core machine).
Error: mean distance from each moved point to its nearest target point [m]. Also: ours with the
exact kernel (the old default), and ``max |T.apply(Y) - TY|``.

Usage: ``.venv/bin/python benchmarks/cpd_vs_pycpd.py [--pairs 3] [--points 2000]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

OURS = dict(beta=0.05, lam=2.0, w=0.0)
PYCPD = dict(alpha=2.0, beta=0.05, w=0.0, tolerance=1e-6, max_iterations=150)


def glass_pairs(n_pairs: int, n_points: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(X fixed, Y moving) pairs in metres: canonical glass -> training glass i."""
    from learning.categories import canonical_model, glass_training_set
    from learning.shape_space import farthest_point_subsample

    _, C = canonical_model("glass")
    _, clouds = glass_training_set(n=n_pairs)
    Y = C[farthest_point_subsample(C, n_points)]
    return [(X[farthest_point_subsample(X, n_points)], Y) for X in clouds]


def mean_distance(TY: np.ndarray, X: np.ndarray) -> float:
    return float(cKDTree(X).query(TY)[0].mean())


def run_ours(X, Y, **extra) -> dict:
    from learning.cpd import NonRigidCPD

    cpd = NonRigidCPD(**OURS, **extra)
    t0 = time.perf_counter()
    TY, T = cpd.register(X, Y)
    dt = time.perf_counter() - t0
    return {"time_s": dt, "error_m": mean_distance(TY, X), "iterations": T.iterations, "kernel": T.kernel,
            "apply_err_m": float(np.abs(T.apply(Y) - TY).max())}


def run_pycpd(X, Y) -> dict:
    import pycpd

    with threadpool_limits(limits=1, user_api="blas"):
        reg = pycpd.DeformableRegistration(X=X, Y=Y, **PYCPD)
        t0 = time.perf_counter()
        TY, _ = reg.register()
        dt = time.perf_counter() - t0
    return {"time_s": dt, "error_m": mean_distance(TY, X), "iterations": reg.iteration}


def measure(n_pairs: int, n_points: int, exact: bool, echo=print) -> dict:
    res = {"ours": [], "pycpd": [], "exact": []}
    for i, (X, Y) in enumerate(glass_pairs(n_pairs, n_points)):
        p, o = run_pycpd(X, Y), run_ours(X, Y)
        res["pycpd"].append(p)
        res["ours"].append(o)
        line = (f"pair {i}: pycpd {p['time_s']:.2f} s, {p['iterations']} it, {p['error_m'] * 1e3:.3f} mm | ours "
                f"({o['kernel']}) {o['time_s']:.2f} s, {o['iterations']} it, {o['error_m'] * 1e3:.3f} mm, "
                f"{p['time_s'] / o['time_s']:.1f}x")
        if exact:
            e = run_ours(X, Y, kernel="exact")
            res["exact"].append(e)
            line += f" | ours exact kernel {e['time_s']:.2f} s, {e['error_m'] * 1e3:.3f} mm"
        echo(line, flush=True)
    return res


def bench(quick: bool):
    from exograsp.bench import Row

    res = measure(1 if quick else 3, 500 if quick else 2000, exact=not quick, echo=lambda *a, **k: None)
    mean = {k: {f: float(np.mean([r[f] for r in v])) for f in ("time_s", "error_m")} for k, v in res.items() if v}
    n = "500" if quick else "2,000"
    rows = [Row(f"NonRigidCPD(beta=0.05, lam=2) defaults, {n}-point glass pairs: time", mean["ours"]["time_s"], "s",
                "pycpd, same pairs", mean["pycpd"]["time_s"]),
            Row("  its mean distance to the target", mean["ours"]["error_m"] * 1e3, "mm", "pycpd",
                mean["pycpd"]["error_m"] * 1e3),
            Row("  max abs(T.apply(Y) - TY)", max(r["apply_err_m"] for r in res["ours"]), "m", "requirement", 1e-9)]
    if res["exact"]:
        rows.append(Row("  ours, exact kernel (the old default): time", mean["exact"]["time_s"], "s", "pycpd",
                        mean["pycpd"]["time_s"]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3, help="glass pairs (3)")
    parser.add_argument("--points", type=int, default=2000, help="points per cloud (2000)")
    parser.add_argument("--no-exact", action="store_true", help="skip ours with the exact kernel")
    args = parser.parse_args()
    res = measure(args.pairs, args.points, exact=not args.no_exact)
    tp = np.mean([r["time_s"] for r in res["pycpd"]])
    to = np.mean([r["time_s"] for r in res["ours"]])
    print(f"mean: pycpd {tp:.2f} s, {np.mean([r['error_m'] for r in res['pycpd']]) * 1e3:.3f} mm | ours {to:.2f} s, "
          f"{np.mean([r['error_m'] for r in res['ours']]) * 1e3:.3f} mm | speed-up {tp / to:.1f}x; "
          f"max |apply(Y) - TY| {max(r['apply_err_m'] for r in res['ours']):.1e} m")


if __name__ == "__main__":
    main()
