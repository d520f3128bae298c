"""The report of a synergy space: scree plot, the hand along each synergy, a markdown page.

* ``scree.png``: the share of variance of each principal component and the cumulative
  share for l = 1…9, beside the paper's SVH numbers (78 % at l = 2, 88 % at l = 3) and the
  human hand's (84 %, 90 %; Santello et al. 1998, 15 joints);
* ``synergy_<k>.png`` (k = 1…min(3, l)): the hand at ``q̄ + t σ_k L_k`` for t = −2, 0, +2
  (σ_k = √explained_variance_k), channels clipped to the SVH limits, rendered offscreen
  from the MuJoCo model (``sim_backend.hand_pose``);
* ``README.md``: the numbers, the pictures, what each synergy moves most.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hardware import svh
from sim_backend.hand_pose import HandPose, offscreen_gl

#: Cumulative explained variance quoted by the paper (Sec. IV) at l = 2 and 3.
PAPER_SVH = {2: 0.78, 3: 0.88}
HUMAN = {2: 0.84, 3: 0.90}
STEPS_SIGMA = (-2.0, 0.0, 2.0)


def scree_plot(space, path: Path) -> Path:
    """Per-component and cumulative explained variance beside the paper's and the human numbers."""
    ratio = np.asarray(space.all_explained_variance_ratio_)
    l = np.arange(1, ratio.size + 1)
    fig = Figure(figsize=(6.4, 4.2), dpi=110)
    ax = fig.subplots()
    ax.bar(l, 100 * ratio, color="#9bb7d4", label="per component (ours)")
    ax.plot(l, 100 * np.cumsum(ratio), "o-", color="#1f4e79", label="cumulative (ours)")
    for ref, style, name in ((PAPER_SVH, "s", "paper, SVH"), (HUMAN, "^", "humans (Santello 1998)")):
        ax.plot(list(ref), [100 * v for v in ref.values()], style, ms=9, mfc="none", mew=2, label=name)
    for k in (2, 3):
        ax.annotate(f"{100 * np.cumsum(ratio)[k - 1]:.0f} %", (k, 100 * np.cumsum(ratio)[k - 1]),
                    textcoords="offset points", xytext=(8, -12))
    ax.set(xlabel="principal components l", ylabel="explained variance [%]", ylim=(0, 102), xticks=l,
           title=f"synergy space of {space.n_samples_} SVH postures")
    ax.grid(alpha=0.3)
    ax.legend(loc="center right")
    fig.tight_layout()
    fig.savefig(path)
    return path


def synergy_postures(space, k: int) -> np.ndarray:
    """Channel postures (3, 9) [rad] at −2σ, mean, +2σ along synergy ``k`` (0-based), clipped to the limits."""
    s = np.zeros((len(STEPS_SIGMA), space.n_components))
    s[:, k] = np.asarray(STEPS_SIGMA) * np.sqrt(space.explained_variance_[k])
    return np.clip(space.inverse_transform(s), svh.CHANNEL_LOWER_RAD, svh.CHANNEL_UPPER_RAD)


def synergy_picture(space, k: int, path: Path, pose=None) -> Path:
    """The hand at −2σ, mean, +2σ along synergy ``k`` (0-based), side by side, as a PNG."""
    pose = pose or HandPose()
    images = [pose.set(q).render() for q in synergy_postures(space, k)]
    fig = Figure(figsize=(9.6, 3.6), dpi=110)
    axes = fig.subplots(1, 3)
    for ax, img, t in zip(axes, images, STEPS_SIGMA):
        ax.imshow(img)
        ax.set_title("mean" if t == 0 else f"{t:+.0f} σ")
        ax.axis("off")
    fig.suptitle(f"synergy {k + 1} ({100 * space.explained_variance_ratio_[k]:.1f} % of the variance)")
    fig.tight_layout()
    fig.savefig(path)
    return path


def write_report(space, out_dir, source: str = "") -> Path:
    """Write ``scree.png``, ``synergy_<k>.png`` and ``README.md`` into ``out_dir``; returns the page."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scree_plot(space, out / "scree.png")
    backend = offscreen_gl()
    pose = HandPose()
    pictures = [synergy_picture(space, k, out / f"synergy_{k + 1}.png", pose).name
                for k in range(min(3, space.n_components))]
    cumulative = np.cumsum(space.all_explained_variance_ratio_)
    lines = [
        "# Synergy space", "",
        (f"{space.n_samples_} postures{f' ({source})' if source else ''}; {space.n_components} synergies kept. "
         "PCA of the 9 SVH channel positions (paper Sec. IV, Eq. 1-2)."), "",
        "| l | per component | cumulative | paper (SVH) | humans |", "|---|---|---|---|---|",
        *[f"| {i + 1} | {100 * r:.1f} % | {100 * c:.1f} % | {_pct(PAPER_SVH.get(i + 1))} | {_pct(HUMAN.get(i + 1))} |"
          for i, (r, c) in enumerate(zip(space.all_explained_variance_ratio_, cumulative))],
        "", "![scree plot](scree.png)", "",
        f"## The hand along the synergies (rendered offscreen, MUJOCO_GL={backend})", "",
        ("Each picture: q = q̄ + t σ L_k for t = −2, 0, +2 (σ the synergy's standard deviation over the "
         "demonstrations), channels clipped to the SVH limits."), "",
    ]
    for k, name in enumerate(pictures):
        top = np.argsort(-np.abs(space.components_[k]))[:3]
        moves = ", ".join(f"{svh.CHANNEL_NAMES[i]} {space.components_[k, i]:+.2f}" for i in top)
        sigma_deg = np.degrees(np.sqrt(space.explained_variance_[k]))
        lines += [f"### Synergy {k + 1}", "", f"Largest loadings: {moves}; σ = {sigma_deg:.1f} deg.", "",
                  f"![synergy {k + 1}]({name})", ""]
    page = out / "README.md"
    page.write_text("\n".join(lines))
    return page


def _pct(v) -> str:
    return "" if v is None else f"{100 * v:.0f} %"
