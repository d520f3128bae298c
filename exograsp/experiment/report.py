"""``OUT/report.md`` and its plots, each result beside the paper's figure.

Plots (PNG, matplotlib's Agg backend): ``synergy_variance.png`` (explained variance per
component vs the paper's 78 % / 88 % for 2 / 3 components), ``shape_space_<cat>.png`` (each
shape component at ±2 std on the canonical model, side view), ``inference_times.png`` (per
stage, vs the paper's 10 ± 0.8 s), ``failures/<object>.png`` (MuJoCo pictures of failures).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import matplotlib
import matplotlib.pyplot as plt
import numpy as np

from exograsp.experiment.evaluate import VARIANTS
from learning.grasp_inference import GraspModel

#: The paper's numbers (Sec. IV and VII).
PAPER = {"synergy_2": 0.78, "synergy_3": 0.88, "glass_sim": "7/7", "sphere_real": "3/4", "glass_real": "8/8",
         "inference_s": (10.0, 0.8)}


PAPER_SHAPES = {"sphere": "Paper: the spheres' one component is a global scale.",
                "glass": "Paper: the glasses' components scale the diameter, the height or both.",
                "mug": "Not in the paper (mugs are its example of objects with parts)."}


def paired_margins(trials: list, a: str, b: str) -> dict:
    """On the trials where variants ``a`` and ``b`` both held: how often ``a``'s lift margin
    is higher / lower than ``b``'s and the median difference [N]."""
    diffs = [t["outcomes"][a]["margin_n"] - t["outcomes"][b]["margin_n"] for t in trials
             if b in t["outcomes"] and t["outcomes"][a]["success"] and t["outcomes"][b]["success"]]
    diffs = [d for d in diffs if np.isfinite(d)]
    return {"both": len(diffs), "higher": sum(d > 0 for d in diffs), "lower": sum(d < 0 for d in diffs),
            "median_diff_n": float(np.median(diffs)) if diffs else 0.0}


def _plt():

    matplotlib.use("Agg")

    return plt


def plot_synergy_variance(path: Path, ratios) -> None:
    plt = _plt()
    cum = np.cumsum(ratios)
    fig, ax = plt.subplots(figsize=(5, 3))
    k = np.arange(1, len(ratios) + 1)
    ax.bar(k, ratios, color="tab:blue", label="per component")
    ax.plot(k, cum, "o-", color="tab:orange", label="cumulative (ours)")
    ax.plot([2, 3], [PAPER["synergy_2"], PAPER["synergy_3"]], "s", color="k", label="paper (SVH, 31 grasps)")
    ax.set_xlabel("synergy component")
    ax.set_ylabel("explained variance")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_shape_space(path: Path, space, category: str) -> None:
    plt = _plt()
    K = space.latent_dim
    fig, axes = plt.subplots(1, K, figsize=(3 * K, 3), squeeze=False)
    std = np.sqrt(space.explained_variance_)
    for k in range(K):
        ax = axes[0, k]
        for sign, colour in ((-2, "tab:blue"), (0, "0.6"), (2, "tab:red")):
            x = np.zeros(K)
            x[k] = sign * std[k]
            p = space.shape(x)
            ax.scatter(p[:, 0], p[:, 2], s=1, color=colour, label=f"{sign:+d} std" if sign else "mean")
        ratio = space.pca_.explained_variance_ratio_[k]
        ax.set_title(f"{category} component {k + 1} ({ratio:.0%})", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("z [m]", fontsize=7)
        ax.legend(fontsize=6, markerscale=5)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_inference_times(path: Path, inference: dict) -> None:
    plt = _plt()
    stages = [s for s in ("registration", "gp", "ik", "total") if s in inference]
    fig, ax = plt.subplots(figsize=(5, 3))
    med = [inference[s]["median"] for s in stages]
    mx = [inference[s]["max"] for s in stages]
    ax.bar(stages, med, color="tab:blue", label="median (ours)")
    ax.scatter(stages, mx, color="tab:orange", zorder=3, label="max (ours)")
    mean, sd = PAPER["inference_s"]
    ax.axhline(mean, color="k", ls="--", label=f"paper: {mean:.0f} ± {sd} s")
    ax.axhline(0.5, color="tab:green", ls=":", label="target 0.5 s")
    ax.set_yscale("log")
    ax.set_ylabel("seconds per object")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_report(out: Path, results: dict, data: dict, models: dict, synergies) -> Path:
    """Write the plots and ``out/report.md``; returns the report's path."""
    out = Path(out)
    plot_synergy_variance(out / "synergy_variance.png", synergies.all_explained_variance_ratio_)
    for c, cd in data.items():
        plot_shape_space(out / f"shape_space_{c}.png", cd.space, c)
    if results["inference_s"]:
        plot_inference_times(out / "inference_times.png", results["inference_s"])
    cfg, cats = results["config"], results["categories"]
    syn = results["synergies"]
    cum = np.cumsum(syn["explained_variance_ratio"])
    lines = [
        "# Grasp experiment: learned synergies from shape, lift test in MuJoCo",
        "",
        f"Categories {', '.join(cfg['categories'])}; seed {cfg['seed']}; {'quick run' if cfg['quick'] else 'full run'}; "
        f"IK: {results['ik']}; wall time {results['wall_s']:.0f} s.",
        "",
        "## Lift success on novel objects (single noisy partial view each)",
        "",
        "| category | training objects / grasps | learned | learned, no IK | mean grasp | nearest grasp | paper |",
        "|---|---|---|---|---|---|---|",
    ]
    paper_for = {"glass": f"{PAPER['glass_sim']} sim, {PAPER['glass_real']} real", "sphere": f"{PAPER['sphere_real']} real",
                 "mug": "—"}
    for c, e in cats.items():
        cells = [f"{e[v]['success']}/{e[v]['n']}" if e[v]["n"] else "—" for v in VARIANTS]
        lines.append(f"| {c} | {e['n_train_objects']} / {e['n_demonstrations']} | " + " | ".join(cells)
                     + f" | {paper_for.get(c, '—')} |")
    lines += ["", "Lift margin (median extra downward load on the object held after a successful "
              f"{results.get('hold_s', 10):g} s hold, N; the ramp stops at 30 N):", "",
              "| category | " + " | ".join(VARIANTS) + " |", "|---|" + "---|" * len(VARIANTS)]
    for c, e in cats.items():
        lines.append(f"| {c} | " + " | ".join("—" if e[v]["margin_n_median"] is None else f"{e[v]['margin_n_median']:.1f}"
                                               for v in VARIANTS) + " |")
    lines += ["", "Learned vs the category's mean grasp, paired on the same objects:", ""]
    for c, e in cats.items():
        cmp = paired_margins(e["trials"], "learned", "mean")
        both = [t for t in e["trials"] if "mean" in t["outcomes"]]
        k_l = sum(t["outcomes"]["learned"]["success"] for t in both)
        lines.append(f"- {c}: success {k_l}/{len(both)} vs {e['mean']['success']}/{len(both)} on the same objects; on the "
                     f"{cmp['both']} objects both held, the learned grasp resisted more load on {cmp['higher']} and "
                     f"less on {cmp['lower']} (median difference {cmp['median_diff_n']:+.1f} N).")
    typed = {c: e["grasp_types"] for c, e in cats.items() if len(e.get("grasp_types", {})) > 1}
    if typed:
        lines += ["", "Grasp types (the operator's ways of grasping a category; the model picks one per view):", ""]
        lines += [f"- {c}: " + "; ".join(f"{n}: {g['n_demonstrations']} demonstrations, chosen for {g['chosen']} test "
                                        f"objects, {g['success']} lifted" for n, g in types.items())
                  for c, types in typed.items()]
    lines += ["", "Failures of the learned grasp: "
              + "; ".join(f"{c}: {e['learned']['failures'] or 'none'}" for c, e in cats.items()), ""]
    own = "synergies_per_category" in results
    lines += ["## Synergy space", "",
              ("Each category's grasps in a synergy space of their own (the plot: the first category's). " if own else "")
              + f"Fitted on {syn['source']}; {syn['n_components']} components kept. Explained variance: 2 components "
              f"{cum[1]:.0%} (paper 78 %), 3 components {cum[min(2, len(cum) - 1)]:.0%} (paper 88 %).", "",
              "![synergy variance](synergy_variance.png)", ""]
    for c, s in results.get("synergies_per_category", {}).items():  # each category's own (or merged runs')
        cum_c = np.cumsum(s["explained_variance_ratio"])
        lines += [f"- {c}: fitted on {s['source']}; {s['n_components']} components; 2 components {cum_c[1]:.0%}, "
                  f"3 components {cum_c[min(2, len(cum_c) - 1)]:.0%}."]
    lines.append("")
    lines += ["## Shape spaces", ""]
    for c, e in cats.items():
        ev = ", ".join(f"{r:.0%}" for r in e["explained_variance_ratio"])
        rmse = ", ".join(f"{v:.3f}" for v in e["loo_rmse"])
        lines += [f"**{c}**: latent components explain {ev} of the deformation variance; GP leave-one-out RMSE per "
                  f"synergy {rmse}. {PAPER_SHAPES.get(c, '')}",
                  "", f"![{c} shape space](shape_space_{c}.png)", ""]
    inf = results["inference_s"]
    if inf:
        lines += ["## Inference time per object", "", "| stage | median s | mean s | max s |", "|---|---|---|---|"]
        lines += [f"| {s} | {v['median']:.3f} | {v['mean']:.3f} | {v['max']:.3f} |" for s, v in inf.items()]
        lines += ["", f"Paper: {PAPER['inference_s'][0]:.0f} ± {PAPER['inference_s'][1]} s per object. Timings on a "
                  "shared 2-core machine.", "", "![inference times](inference_times.png)", ""]
    lines += ["## Per object", ""]
    for c, e in cats.items():
        lines += [f"### {c}", "", "| object | pose (x, y, yaw) | grasp type | learned | mean | nearest | margin N (learned) |",
                  "|---|---|---|---|---|---|---|"]
        for t in e["trials"]:
            o = t["outcomes"]
            pose = f"{t['pose']['xy_m'][0]:+.3f}, {t['pose']['xy_m'][1]:+.3f}, {t['pose']['yaw_rad']:+.2f}"
            cell = {v: ("ok" if o[v]["success"] else o[v]["failure"]) if v in o else "—"
                    for v in ("learned", "mean", "nearest")}
            m = o["learned"]["margin_n"]
            lines.append(f"| {t['name']} | {pose} | {t.get('grasp_type') or '—'} | {cell['learned']} | {cell['mean']} | "
                         f"{cell['nearest']} | "
                         f"{'' if not np.isfinite(m) else f'{m:.1f}'} |")
        pictures = [t for t in e["trials"] if t["image"]]
        if pictures:
            lines += [""] + [f"![{t['name']}: {t['outcomes']['learned']['failure']}]"
                             f"({Path(t['image']).relative_to(out)})" for t in pictures]
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def merge_runs(run_dirs, out) -> dict:
    """One results.json and report.md in ``out`` from several runs' folders (e.g. one per
    category run in parallel): their categories side by side, inference times over all
    trials; the models and failure pictures are copied. Returns the merged results."""

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    merged, data, models = None, {}, {}
    for run in map(Path, run_dirs):
        r = json.loads((run / "results.json").read_text())
        if merged is None:
            merged = {**r, "categories": {}, "wall_s": 0.0}
            merged["config"] = {**r["config"], "categories": [], "out": str(out)}
        for c, e in r["categories"].items():
            for t in e["trials"]:
                if t["image"]:
                    dst = out / "failures" / Path(t["image"]).name
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(t["image"], dst)
                    t["image"] = str(dst)
            merged["categories"][c] = e
            merged["config"]["categories"].append(c)
            merged.setdefault("synergies_per_category", {})[c] = r["synergies"]
            shutil.copytree(run / "models" / c, out / "models" / c, dirs_exist_ok=True)
            models[c] = GraspModel.load(out / "models" / c)
            data[c] = SimpleNamespace(space=models[c].shape_space)
        merged["wall_s"] = max(merged["wall_s"], r["wall_s"])
    times: dict[str, list] = {}
    for e in merged["categories"].values():
        for t in e["trials"]:
            for k, v in t["timings_s"].items():
                times.setdefault(k, []).append(v)
    merged["inference_s"] = {k: {"median": float(np.median(v)), "mean": float(np.mean(v)), "max": float(np.max(v))}
                             for k, v in times.items()}
    (out / "results.json").write_text(json.dumps(merged, indent=1))
    write_report(out, merged, data, models, next(iter(models.values())).synergy_space)
    return merged
