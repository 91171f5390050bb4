"""PNG plots of a labelling run: components along episodes, returns per task and per profile.

Figures are drawn with matplotlib's object API on an Agg canvas (no pyplot, no global backend
switch) and each file is written under a temporary name and renamed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from arfm.data.labels import atomic_write

if TYPE_CHECKING:
    from arfm.rewards.compute import FrameLabels
    from arfm.rewards.summary import EpisodeScores


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    return path


def _short(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def plot_components(
    path: Path, table: pa.Table, components: Sequence[str], episodes: Sequence[int]
) -> Path:
    """One panel per component (and the reward), one line per episode, frame on the x-axis."""
    names = [*components, "reward"]
    ncols = 4
    nrows = math.ceil(len(names) / ncols)
    fig = Figure(figsize=(4 * ncols, 2.6 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    ep_col = table.column("episode_index").to_numpy()
    frame = table.column("frame_index").to_numpy()
    for ax, name in zip(axes, names, strict=False):
        values = table.column(name).to_numpy()
        for ep in episodes:
            rows = ep_col == ep
            ax.plot(frame[rows], values[rows], lw=1, label=f"episode {ep}")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7)
    fig.suptitle("Dense reward components along episodes (unweighted)")
    return _save(fig, path)


def plot_returns_per_task(
    path: Path, returns: Mapping[int, float], tasks: Mapping[int, str]
) -> Path:
    """Box plot of the episode return G_0 for each task."""
    names = sorted(set(tasks.values()))
    data = [[g for ep, g in returns.items() if tasks[ep] == t] for t in names]
    fig = Figure(figsize=(8, 0.4 * len(names) + 1.5), layout="constrained")
    ax = fig.subplots()
    ax.boxplot(data, orientation="horizontal", tick_labels=[_short(t) for t in names])
    ax.set_xlabel("episode return G_0")
    ax.tick_params(labelsize=7)
    ax.set_title("Return per task")
    return _save(fig, path)


def plot_returns_per_profile(
    path: Path,
    returns: Mapping[int, float],
    tasks: Mapping[int, str],
    profiles: Mapping[int, tuple[str, int | None]],
) -> Path:
    """Box plot per corruption profile (best quality first) of returns z-scored within each task.

    Returns of different tasks have different scales; z-scoring within a task puts every task's
    episodes on one axis, so the plot shows how profiles rank whatever the task.
    """
    by_task: dict[str, list[int]] = {}
    for ep in profiles:
        by_task.setdefault(tasks[ep], []).append(ep)
    z = {}
    for eps in by_task.values():
        g = np.array([returns[e] for e in eps])
        sd = g.std()
        for e, v in zip(eps, g, strict=True):
            z[e] = (v - g.mean()) / sd if sd > 0 else 0.0
    order = sorted({p for p in profiles.values()}, key=lambda p: (p[1] is None, p[1] or 0, p[0]))
    data = [[z[e] for e, p in profiles.items() if p == prof] for prof in order]
    labels = [name if rank is None else f"{name} (rank {rank})" for name, rank in order]
    fig = Figure(figsize=(8, 0.45 * len(order) + 1.5), layout="constrained")
    ax = fig.subplots()
    ax.boxplot(data, orientation="horizontal", tick_labels=labels)
    ax.invert_yaxis()
    ax.set_xlabel("episode return G_0, z-scored within its task")
    ax.tick_params(labelsize=8)
    ax.set_title("Return per corruption profile (best quality at the top)")
    return _save(fig, path)


def plot_ranking(
    path: Path,
    scores: Mapping[int, float],
    success: Mapping[int, bool | None],
    lengths: Mapping[int, int],
    tasks: Mapping[int, str],
    ranked: Mapping,
) -> Path:
    """Left: each episode's mean standardised advantage against its length, by outcome (a good
    advantage falls with length and puts failures below successes). Right: the three ranking
    figures per task, with the means and the signs that are right."""
    from arfm.rewards.profiles import METRICS

    fig = Figure(figsize=(13, 0.35 * len(ranked["per_task"]) + 3.5), layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=(1, 1.2))
    for outcome, marker, label in (
        (True, "o", "successful"),
        (False, "x", "failed"),
        (None, ".", "unknown"),
    ):
        eps = [e for e in scores if success.get(e) is outcome]
        if eps:
            left.scatter(
                [lengths[e] for e in eps],
                [scores[e] for e in eps],
                marker=marker,
                s=14,
                label=label,
            )
    left.set_xlabel("episode length (frames)")
    left.set_ylabel("episode mean of the standardised advantage")
    left.legend(fontsize=8)
    left.set_title("Advantage against length")
    names = list(ranked["per_task"])
    y = np.arange(len(names))
    for i, metric in enumerate(METRICS):
        values = [ranked["per_task"][t][metric] for t in names]
        shown = [np.nan if v is None else v for v in values]
        mean = ranked["mean"][metric]
        label = f"{metric} (mean {'n/a' if mean is None else f'{mean:.2f}'})"
        right.barh(y + (i - 1) * 0.27, shown, height=0.27, label=label)
    right.set_yticks(y, [_short(t) for t in names], fontsize=7)
    right.invert_yaxis()
    right.axvline(0, color="k", lw=0.6)
    right.set_xlim(-1, 1)
    right.set_xlabel("rho_rank, rho_length_success: -1 is right; auc_success: 1 is right")
    right.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=3)
    right.set_title("How the advantages rank, per task")
    return _save(fig, path)


def write_plots(
    directory: Path, labels: FrameLabels, scores: EpisodeScores, n_episodes: int
) -> dict[str, Path]:
    """All plots of a labelling run into ``directory`` (the components of ``n_episodes``
    episodes spread over the dataset): name -> file."""
    directory.mkdir(parents=True, exist_ok=True)
    returns, tasks = scores.returns, scores.tasks
    episodes = sorted(returns)
    picks = sorted({episodes[int(i)] for i in np.linspace(0, len(episodes) - 1, n_episodes)})
    out = {
        "plot_components": plot_components(
            directory / "components.png", labels.table, labels.used, picks
        ),
        "plot_returns_per_task": plot_returns_per_task(
            directory / "returns_per_task.png", returns, tasks
        ),
        "plot_ranking": plot_ranking(
            directory / "ranking.png",
            scores.mean_advantage,
            scores.success,
            scores.lengths,
            tasks,
            scores.ranked,
        ),
    }
    if scores.profiles:
        out["plot_returns_per_profile"] = plot_returns_per_profile(
            directory / "returns_per_profile.png", returns, tasks, scores.profiles
        )
    return out
