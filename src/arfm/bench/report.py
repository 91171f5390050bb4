"""Result tables (Markdown, the paper's layout) and plots of the demo and the bench.

A cell is a success rate pooled over the training seeds and evaluation episodes of one
(method, suite, noise), with its 95% Wilson interval: ``81.2 [74.0, 86.8]`` (percent). The
spread between training seeds is reported beside it where there are several seeds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from arfm.eval.metrics import (
    newcombe_interval,
    paired_state_bootstrap_difference,
    seed_bootstrap_difference,
    wilson_interval,
)


@dataclass(frozen=True)
class Cell:
    """Episodes pooled over seeds: successes out of n, and the per-seed success rates."""

    successes: int
    n: int
    seed_srs: tuple[float, ...] = ()
    seeds: tuple = ()
    """The training seeds of ``seed_srs``, in their order (() where the caller did not say)."""

    @property
    def sr(self) -> float:
        return self.successes / self.n if self.n else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.n)

    @property
    def seed_std(self) -> float | None:
        k = len(self.seed_srs)
        if k < 2:
            return None
        mean = sum(self.seed_srs) / k
        return math.sqrt(sum((s - mean) ** 2 for s in self.seed_srs) / (k - 1))

    def text(self) -> str:
        if not self.n:
            return "–"
        lo, hi = self.ci
        out = f"{100 * self.sr:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"
        if self.seed_std is not None:
            out += f" ±{100 * self.seed_std:.1f}"
        return out


def read_result(path: str | Path) -> dict:
    """An evaluation result JSON of the runner, checked to hold what the tables read (``eval/tasks``:
    task -> per-episode ``successes``); a file that does not is named, with what to do."""
    path = Path(path)
    try:
        result = json.loads(path.read_text())
    except ValueError as err:
        raise ValueError(f"{path} is not valid JSON ({err}): {_REDO}") from None
    tasks = result.get("eval/tasks") if isinstance(result, dict) else None
    if not isinstance(tasks, dict) or not all(
        isinstance(t, dict) and isinstance(t.get("successes"), list) for t in tasks.values()
    ):
        raise ValueError(
            f"{path} is not an evaluation result (no 'eval/tasks' with per-episode "
            f"'successes'): {_REDO}"
        )
    if not any(t["successes"] for t in tasks.values()):
        raise ValueError(f"{path} holds no episode: {_REDO}")
    return result


_REDO = "move it away and run the bench again to evaluate that unit anew"


def read_seeds(paths: Mapping[int, Path]) -> dict[int, dict]:
    """seed -> :func:`read_result` for every seed whose evaluation file is there."""
    return {seed: read_result(path) for seed, path in paths.items() if path.is_file()}


def pool(results: Sequence[Mapping]) -> Cell:
    """Pool runner results (``eval/tasks`` with per-episode ``successes``) of several seeds."""
    successes = n = 0
    srs = []
    for r in results:
        s = sum(int(sum(t["successes"])) for t in r["eval/tasks"].values())
        k = sum(len(t["successes"]) for t in r["eval/tasks"].values())
        successes, n = successes + s, n + k
        srs.append(s / k if k else float("nan"))
    return Cell(successes, n, tuple(srs))


def paired_seeds(by_noise: dict, noises: list[str]) -> list:
    """The seeds evaluated at every one of ``noises`` (a partial run's averages pool those)."""
    common = None
    for n in noises:
        seeds = set(by_noise.get(n, {}))
        common = seeds if common is None else common & seeds
    return sorted(common or ())


def pool_seeds(per_seed: Sequence[Sequence[Mapping]], seeds: Sequence = ()) -> Cell:
    """Pool several results per seed (e.g. noise levels): one SR per seed, episodes pooled;
    ``seeds`` names the training seed of each entry of ``per_seed``."""
    cells = [pool(rs) for rs in per_seed]
    return Cell(
        sum(c.successes for c in cells),
        sum(c.n for c in cells),
        tuple(c.sr for c in cells),
        tuple(seeds),
    )


def cell_record(cell: Cell) -> dict:
    """A cell as results.json keeps it: its episodes and per-seed SRs."""
    return {"successes": cell.successes, "n": cell.n, "seed_srs": list(cell.seed_srs)}


def gap_ratio(by: dict, method: str, seeds: Sequence, noises: Sequence[str]) -> float:
    """(SR - SR_fm) / (SR_fm_oracle - SR_fm) of ``method`` with each SR pooled over ``seeds``
    and ``noises`` (by: method -> noise label -> {seed: result}); NaN without a gap."""

    def sr(name: str) -> float:
        return pool([by[name][n][k] for n in noises for k in seeds]).sr

    gap = sr("fm_oracle") - sr("fm")
    return (sr(method) - sr("fm")) / gap if gap > 0 else float("nan")


def seed_cells(
    results: dict, suites: Sequence[str], method: str, noises: Sequence[str], seeds
) -> list:
    """(successes, episodes) per training seed of ``method``, pooled over ``suites`` and
    ``noises`` (results: suite -> method -> noise label -> {seed: result})."""
    cells = []
    for k in seeds:
        cell = pool([results[s][method][n][k] for s in suites for n in noises])
        cells.append((cell.successes, cell.n))
    return cells


@dataclass(frozen=True)
class Difference:
    """SR of one method minus a reference's over the seeds both have, with two 95% intervals:
    Newcombe's (episodes independent) and the seed bootstrap's (training seeds, paired, and
    their episodes: arfm.eval.metrics.seed_bootstrap_difference)."""

    point: float
    newcombe: tuple[float, float]
    bootstrap: tuple[float, float]
    seeds: int
    paired: tuple[float, float] | None = None
    """The paired bootstrap's interval over seeds and evaluation states
    (arfm.eval.metrics.paired_state_bootstrap_difference); None where the two methods' episodes
    are not the same states."""


def difference(
    results: dict, suites: Sequence[str], method: str, reference: str, noises: Sequence[str]
) -> Difference | None:
    """``method`` − ``reference`` pooled over ``suites`` and ``noises``, seed k of both paired,
    over the seeds both have at every noise level and suite (None: no such seed)."""
    seeds = sorted(
        set.intersection(
            *(
                set(paired_seeds(results[s].get(x, {}), list(noises)))
                for s in suites
                for x in (method, reference)
            )
        )
    )
    if not seeds:
        return None
    a, b = (seed_cells(results, suites, x, noises, seeds) for x in (method, reference))
    (ka, na), (kb, nb) = (tuple(map(sum, zip(*c, strict=True))) for c in (a, b))
    point, low, high = seed_bootstrap_difference(a, b)
    paired = None
    ea, eb = (episode_matrix(results, suites, x, noises, seeds) for x in (method, reference))
    if ea is not None and ea[0] == eb[0]:
        paired = paired_state_bootstrap_difference(ea[1], eb[1])[1:]
    return Difference(point, newcombe_interval(ka, na, kb, nb), (low, high), len(seeds), paired)


def episode_matrix(
    results: dict, suites: Sequence[str], method: str, noises: Sequence[str], seeds: Sequence
) -> tuple[list, list[list[bool]]] | None:
    """``method``'s outcomes [seeds, states] over ``suites`` and ``noises`` with the states'
    keys (suite, noise, task, episode) in column order; None where the seeds did not all play
    the same states."""
    keys, rows = None, []
    for k in seeds:
        row_keys, row = [], []
        for s in suites:
            for n in noises:
                for task, t in sorted(results[s][method][n][k]["eval/tasks"].items()):
                    row_keys += [(s, n, task, e) for e in range(len(t["successes"]))]
                    row += [bool(x) for x in t["successes"]]
        if keys is not None and row_keys != keys:
            return None
        keys = row_keys
        rows.append(row)
    return keys, rows


def points(d: float) -> str:
    """A difference of SRs in signed points, one decimal, halves away from zero (+1.3 and -1.3
    for +-1/80, where plain rounding of the binary float gives +1.2 and -1.3 or the like)."""
    tenths = math.floor(abs(round(1000 * d, 6)) + 0.5)
    return f"{'-' if d < 0 and tenths else '+'}{tenths / 10:.1f}"


def interval_points(bounds: tuple[float, float]) -> str:
    return f"[{points(bounds[0])}, {points(bounds[1])}]"


def comparisons(names: Sequence[str]) -> list[tuple[str, str]]:
    """The (method, reference) pairs a difference table shows by default: every one of
    ``names`` against fm (the oracle filter too), and arfm against rwr (adaptive against fixed
    alpha), among those present."""
    pairs = [(m, "fm") for m in names if m != "fm"] if "fm" in names else []
    return pairs + ([("arfm", "rwr")] if {"arfm", "rwr"} <= set(names) else [])


def pooled_noise(noise: Sequence[float]) -> dict[str, list[str]]:
    """A difference table's one setting: every noise level pooled, {"σ ∈ {0, 0.2}": ["0", "0.2"]}."""
    labels = [f"{s:g}" for s in noise]
    return {f"σ ∈ {{{', '.join(labels)}}}": labels}


def difference_table(
    results: dict,
    suites: Sequence[str],
    pairs: Sequence[tuple[str, str]],
    settings: Mapping[str, Sequence[str]],
    heading: str | None = None,
) -> str:
    """A section of :class:`Difference` rows: every (method, reference) of ``pairs`` at every
    noise setting (label -> noise labels pooled); empty where no pair has a common seed."""
    rows = []
    for setting, noises in settings.items():
        for m, ref in pairs:
            d = difference(results, suites, m, ref, noises)
            if d is None:
                continue
            paired = "–" if d.paired is None else interval_points(d.paired)
            rows.append([
                setting, f"{method_label(m)} − {method_label(ref)}", points(d.point),
                interval_points(d.newcombe), interval_points(d.bootstrap), paired, str(d.seeds),
            ])  # fmt: skip
    if not rows:
        return ""
    heading = heading or f"Differences over all suites ({', '.join(suites)})"
    return (
        f"\n## {heading}\n\nSR of the first method minus "
        "the second's in points, episodes of all suites and seeds pooled. Newcombe: the 95% "
        "interval that treats episodes as independent; seed bootstrap: the 95% percentile "
        "interval of a bootstrap over training seeds (seed k of both paired) and their episodes, "
        "which carries the spread between seeds (arfm.eval.metrics); with few seeds it still "
        "understates that spread (a percentile bootstrap over n clusters shrinks their variance "
        "by (n - 1) / n, and 3 seeds give 10 distinct draws). Both treat the two methods' "
        "episodes as independent, but every method and seed plays the same evaluation states "
        "(task, episode, noise level), and two policies tend to succeed on the same easy ones; "
        "paired: the 95% percentile interval of a bootstrap that draws training seeds and "
        "states jointly for both methods, which keeps that correlation (narrower than the "
        "others where the methods agree state by state).\n\n"
        + markdown_table(
            ["noise", "difference", "points", "Newcombe", "seed bootstrap", "paired", "seeds"],
            rows,
        )
    )


def mean_diagnostic(summaries: Mapping, name: str, key: str) -> float | None:
    """The mean over seeds of one training diagnostic of a run unit, from its training
    summaries (``means``); None where no seed logged it."""
    vals = [s["means"][key] for s in summaries.get(name, []) if key in s["means"]]
    return sum(vals) / len(vals) if vals else None


def method_label(method: str) -> str:
    """How a method is named in tables and plots: the oracle reference says that it is one."""
    return "fm_oracle (oracle filter)" if method == "fm_oracle" else method


def method_style(method: str) -> str:
    """Line style in plots: the oracle reference is dashed, as a reference line."""
    return "--" if method == "fm_oracle" else "-"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def grid_table(
    cells: Mapping[str, Mapping[str, Cell]],
    columns: Sequence[str],
    corner: str = "method",
    average: str | None = None,
    column_label=str,
) -> str:
    """Rows = methods, columns = e.g. suites or noise levels; optional pooled average column,
    – in a row that lacks a column (an average of the columns present would stand for all)."""
    header = [corner, *(column_label(c) for c in columns)] + ([average] if average else [])
    rows = []
    for method, by_col in cells.items():
        row = [method_label(method)] + [by_col[c].text() if c in by_col else "–" for c in columns]
        if average and not all(c in by_col for c in columns):
            row.append("–")
        elif average:
            present = [by_col[c] for c in columns]
            avg = Cell(
                sum(c.successes for c in present),
                sum(c.n for c in present),
                _mean_seed_srs(present),
            )
            row.append(avg.text())
        rows.append(row)
    return markdown_table(header, rows)


def _mean_seed_srs(cells: Sequence[Cell]) -> tuple[float, ...]:
    """Per-seed averages over columns, seed k's SRs averaged: () (no spread between seeds) where
    the columns hold different seeds, or, for cells that do not name their seeds, different
    numbers of them."""
    if not cells:
        return ()
    named = [c.seeds for c in cells if c.seeds]
    if named:
        if len(named) < len(cells) or len({frozenset(s) for s in named}) != 1:
            return ()
        order = sorted(named[0])
        per_column = [
            [dict(zip(c.seeds, c.seed_srs, strict=True))[k] for k in order] for c in cells
        ]
    else:
        per_column = [c.seed_srs for c in cells]
    if len({len(c) for c in per_column}) != 1:
        return ()
    return tuple(
        sum(col[i] for col in per_column) / len(per_column) for i in range(len(per_column[0]))
    )


def noise_label(sigma: str | float) -> str:
    return f"σ = {float(sigma):g}"


def plot_sr_vs_noise(
    path: Path,
    cells: Mapping[str, Mapping[str, Cell]],
    title: str,
    xlabel: str = "action noise σ",
) -> Path:
    """SR (with 95% intervals) against action-noise sigma (or another number: ``xlabel``), one
    line per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    for i, (method, by_noise) in enumerate(cells.items()):
        xs = sorted(by_noise, key=float)
        sr = [100 * by_noise[x].sr for x in xs]
        lo = [100 * (by_noise[x].sr - by_noise[x].ci[0]) for x in xs]
        hi = [100 * (by_noise[x].ci[1] - by_noise[x].sr) for x in xs]
        ax.errorbar(
            [float(x) for x in xs],
            sr,
            yerr=[lo, hi],
            marker="o",
            capsize=3,
            label=method_label(method),
            color=f"C{i}",
            linestyle=method_style(method),
        )
    ax.set_xticks(sorted({float(x) for by_noise in cells.values() for x in by_noise}))
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_training(path: Path, logs: Mapping[str, Sequence[Mapping]]) -> Path:
    """Loss, alpha and ESS fraction along training, one line per method; and ReinboT's
    conditioning when a run logged one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("train/loss", "weighted loss"),
        ("train/alpha", "alpha"),
        ("train/ess_frac", "ESS / B"),
    ]
    if any("train/cond_rms" in r for rows in logs.values() for r in rows):
        panels.append(("train/cond_rms", "ReinboT conditioning (RMS)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.7 * len(panels), 3.2), dpi=120)
    colors = {method: f"C{i}" for i, method in enumerate(logs)}  # one colour per method
    for ax, (key, label) in zip(axes, panels, strict=True):
        for method, rows in logs.items():
            pts = [(r["step"], r[key]) for r in rows if key in r]
            if pts:
                ax.plot(
                    *zip(*pts, strict=True),
                    label=method_label(method),
                    lw=1,
                    color=colors[method],
                    linestyle=method_style(method),
                )
        ax.set_xlabel("step")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if key == "train/loss":
            ax.set_yscale("log")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
