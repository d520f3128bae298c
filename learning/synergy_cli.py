"""``exograsp synergies ...``: the synergy space of a demonstration set (paper Sec. IV).

* ``fit DEMO --out synergies.npz [--n-components L] [--json]``: DEMO is an ``exograsp export``
  folder or its Parquet file; one posture per row (``channel_q_rad``, the 9 SVH channels);
  prints the explained variance for l = 1…9 (``--json``: ``n_postures``, ``labels``,
  ``explained_variance_ratio`` (cumulative, l = 1…9), ``reconstruction_error_rad`` (l = 1…9),
  ``out``);
* ``report synergies.npz --out DIR``: ``scree.png`` beside the paper's and the human
  numbers, ``synergy_<k>.png`` (the hand at −2σ, mean, +2σ along synergy k = 1…3, rendered
  offscreen from the MuJoCo model) and ``README.md`` (``learning.synergy_report``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def load_demonstrations(path) -> tuple[np.ndarray, list[str]]:
    """``(Q (n, 9) channel postures [rad], labels (n,))`` of an export folder or Parquet file;
    checks that the channels are the SVH's, in ``hardware.svh.CHANNEL_NAMES`` order."""
    import pyarrow.parquet as pq

    from hardware import svh
    from learning.errors import LearningError
    from recordings.export import PARQUET_NAME

    path = Path(path)
    file = path / PARQUET_NAME if path.is_dir() else path
    if not file.is_file():
        raise LearningError(f"{path}: no demonstration set here; expected an 'exograsp export' folder "
                            f"(with {PARQUET_NAME}) or a .parquet file")
    try:
        table = pq.read_table(file)
    except Exception as exc:
        raise LearningError(f"{file}: not a readable Parquet file ({type(exc).__name__}: {exc})") from exc
    missing = {"label", "channel_q_rad"} - set(table.column_names)
    if missing:
        raise LearningError(f"{file}: columns {sorted(missing)} missing; export it with 'exograsp export'")
    names = json.loads((table.schema.metadata or {}).get(b"exograsp.channel_names", b"[]"))
    if names and [n.removeprefix(svh.PREFIX) for n in names] != list(svh.CHANNEL_NAMES):
        raise LearningError(f"{file}: channel columns are {names}, expected the SVH's {list(svh.CHANNEL_NAMES)}")
    Q = np.asarray(table.column("channel_q_rad").to_pylist(), dtype=float)
    if Q.ndim != 2 or Q.shape[0] < 2:
        raise LearningError(f"{file}: {Q.shape[0] if Q.ndim else 0} postures; a synergy space needs at least 2")
    return Q, [str(x) for x in table.column("label").to_pylist()]


def fit_summary(Q: np.ndarray, labels: list[str]) -> dict:
    """Cumulative explained variance and RMS reconstruction error q → s → q [rad] for every l."""
    from learning.synergies import SynergySpace

    full = SynergySpace(n_components=min(9, Q.shape[0] - 1)).fit(Q)
    cumulative = np.cumsum(full.all_explained_variance_ratio_)
    errors = [SynergySpace(n_components=l).fit(Q).reconstruction_error_rad(Q) for l in range(1, full.n_components + 1)]
    return {"n_postures": int(Q.shape[0]), "labels": labels,
            "explained_variance_ratio": [round(float(x), 6) for x in cumulative],
            "reconstruction_error_rad": [round(float(e), 6) for e in errors] + [0.0] * (9 - len(errors))}


def _fit(args) -> int:
    from learning.synergies import SynergySpace

    Q, labels = load_demonstrations(args.demo)
    space = SynergySpace(n_components=args.n_components).fit(Q)
    out = space.save(args.out)
    summary = {**fit_summary(Q, labels), "n_components": args.n_components, "out": str(out)}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"synergy space of {summary['n_postures']} postures, l = {args.n_components}: {out}")
    print(f"{'l':>3}{'explained':>11}{'RMS q->s->q':>13}")
    for l, (v, e) in enumerate(zip(summary["explained_variance_ratio"], summary["reconstruction_error_rad"]), 1):
        print(f"{l:>3}{100 * v:>10.1f}%{np.degrees(e):>10.2f} deg")
    print("paper (SVH): 78 % (l = 2), 88 % (l = 3); humans: 84 %, 90 %")
    return 0


def _report(args) -> int:
    from learning.synergies import SynergySpace
    from learning.synergy_report import write_report

    page = write_report(SynergySpace.load(args.space), args.out, source=str(args.space))
    print(f"report: {page}")
    return 0


def register(subparsers) -> None:
    from learning.cli import _run

    p = subparsers.add_parser("synergies", help="postural synergies: fit a synergy space, report it",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="synergies_command", metavar="ACTION", required=True)
    f = sub.add_parser("fit", help="fit the synergy space (PCA of the channel postures) of a demonstration set",
                       description="PCA of the 9 SVH channel postures of an exported demonstration set "
                                   "(paper Eq. 1-2); writes one .npz file.")
    f.add_argument("demo", type=Path, metavar="DEMO", help="'exograsp export' folder or its .parquet file")
    f.add_argument("--out", type=Path, required=True, metavar="FILE", help="output .npz (e.g. synergies.npz)")
    f.add_argument("--n-components", type=int, default=3, metavar="L", help="synergies kept (1-9, default 3)")
    f.add_argument("--json", action="store_true", help="print n_postures, labels, explained variance as JSON")
    f.set_defaults(func=_run(_fit))
    r = sub.add_parser("report", help="scree plot, pictures of the hand along the synergies, a markdown page",
                       description="Scree plot beside the paper's numbers and renders of the hand at -2σ, mean, "
                                   "+2σ along the first 3 synergies (MuJoCo offscreen; MUJOCO_GL=egl or osmesa).")
    r.add_argument("space", type=Path, metavar="SYNERGIES", help=".npz written by 'synergies fit'")
    r.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    r.set_defaults(func=_run(_report))
