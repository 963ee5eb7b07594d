"""Aggregate statistics of the RL benchmark with rliable (the ``eval`` extra).

rliable (Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice") is the
library the field cites for interquartile means (IQM), stratified-bootstrap confidence
intervals and performance profiles; marl-eval builds on it but pins pandas 1.4 and
colorcet 3.0.0 and does not install on Python 3.11 with this project's pandas.

A row's scores are every rollout of it: (training runs × evaluation episodes) values; a
scripted law has one run. Per task the CI is rliable's stratified bootstrap with the task
as the single stratum (a percentile bootstrap over the rollouts), so it covers both the
evaluation episodes' and the training seeds' spread.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

BOOTSTRAP_REPS = 2000
CONFIDENCE = 0.95


def _rliable() -> tuple[object, object]:
    from sync_env.extras import require

    require("eval", ["rliable"], "the RL benchmark's statistics")
    from rliable import library, metrics

    return library, metrics


def iqm_ci(
    scores: Mapping[str, np.ndarray], reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> dict[str, tuple[float, float, float]]:
    """label -> (IQM, CI low, CI high) of each row's scores (any shape; all rollouts pooled)."""
    library, metrics = _rliable()
    data = {k: np.asarray(v, dtype=float).reshape(-1, 1) for k, v in scores.items()}
    if any(v.size == 0 for v in data.values()):
        raise ValueError("every row needs at least one score")
    np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
    point, interval = library.get_interval_estimates(  # type: ignore[attr-defined]
        data,
        lambda x: np.array([metrics.aggregate_iqm(x)]),  # type: ignore[attr-defined]
        reps=reps,
        confidence_interval_size=CONFIDENCE,
    )
    return {k: (float(point[k][0]), float(interval[k][0, 0]), float(interval[k][1, 0])) for k in data}


def performance_profile(
    scores: Mapping[str, Mapping[str, np.ndarray]],
    path: Path,
    taus: Sequence[float] | None = None,
    reps: int = BOOTSTRAP_REPS,
    seed: int = 0,
) -> None:
    """One panel per task: the fraction of a row's rollouts with score > τ against τ, with
    rliable's bootstrap 95% bands. ``scores``: task -> label -> scores."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sync_env.baselines.output import save_figure

    library, _ = _rliable()
    grid = np.linspace(-0.25, 1.25, 61) if taus is None else np.asarray(taus, dtype=float)
    tasks = list(scores)
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.8), squeeze=False, sharey=True)
    colours = plt.get_cmap("tab10")
    labels = sorted({label for rows in scores.values() for label in rows})
    for ax, task in zip(axes[0], tasks, strict=True):
        rows = {k: np.asarray(v, dtype=float).reshape(-1, 1) for k, v in scores[task].items()}
        np.random.seed(seed)
        profiles, bands = library.create_performance_profile(rows, grid, reps=reps)  # type: ignore[attr-defined]
        for label in rows:
            c = colours(labels.index(label) % 10)
            ax.plot(grid, profiles[label], color=c, label=label, lw=1.4)
            ax.fill_between(grid, bands[label][0], bands[label][1], color=c, alpha=0.2, lw=0)
        ax.set_title(task)
        ax.set_xlabel("normalised score τ")
        ax.axvline(1.0, color="grey", ls=":", lw=0.8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("fraction of rollouts with score > τ")
    handles, names = [], []
    for ax in axes[0]:
        for h, n in zip(*ax.get_legend_handles_labels(), strict=True):
            if n not in names:
                handles.append(h)
                names.append(n)
    fig.legend(handles, names, loc="lower center", ncol=min(len(names), 6), fontsize=8)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    save_figure(fig, path, dpi=110)
    plt.close(fig)
