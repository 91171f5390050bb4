"""`arfm bench --protocol fewshot`: learning from k demonstrations per task.

    units  every method of the bench at k in the preset's grid (the paper: 10, 20, 30)
    data   the preset's few-shot suite (the long-horizon ``long``), collected once with the
           preset's demonstrations per task (at least max(k)) and labelled once
    noise  sigma in {0.10, 0.15, 0.20}

The k demonstrations of a task are its first k episodes in collection order. The collector
assigns corruption profiles in a fixed rotation, offset by task and collection seed, so the first
k of a task mix qualities; the order is the same for every method and training seed, and the
selections are nested (the 10 are inside the 20). The labels are the whole dataset's (advantages
standardised per task over all its episodes, as in a real dataset of many demonstrations of
which a few are used), shared by every k. Each (method, k, seed) is one run
folder ``runs/<suite>/<method>-k<k>/seed<s>`` with one evaluation JSON per noise level, so the run
resumes per unit and ``--report_only`` rebuilds the tables from the JSONs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench import protocols
from arfm.bench.protocol import Entry, Protocol, Unit, entries
from arfm.bench.report import (
    Cell,
    comparisons,
    difference_table,
    grid_table,
    markdown_table,
    method_label,
    plot_sr_vs_noise,
    pool,
    pool_seeds,
    pooled_noise,
)

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig
    from arfm.bench.presets import BenchPreset

NOISE = (0.1, 0.15, 0.2)


@dataclass(frozen=True)
class Shot(Unit):
    """One few-shot unit: a method trained on the first k demonstrations of each task."""

    @property
    def k(self) -> int:
        return self.setting("data.episodes_per_task")


def shots(methods: tuple[str, ...], ks: tuple[int, ...]) -> list[Shot]:
    return [Shot(f"{m}-k{k}", m, (("data.episodes_per_task", k),)) for m in methods for k in ks]


def cells(results: dict, methods, ks) -> dict[str, dict[str, Cell]]:
    """method -> "k" -> the SR pooled over the noise levels (and seeds evaluated at all)."""
    noises = [f"{s:g}" for s in NOISE]
    out: dict[str, dict[str, Cell]] = {}
    for m in methods:
        for k in ks:
            by = results.get(f"{m}-k{k}", {})
            seeds = set.intersection(*(set(by.get(n, {})) for n in noises))
            if seeds:
                per_seed = [[by[n][s] for n in noises] for s in sorted(seeds)]
                out.setdefault(m, {})[str(k)] = pool_seeds(per_seed, sorted(seeds))
    return out


def shot_comparisons(methods: tuple[str, ...], ks: tuple[int, ...]) -> list[tuple[str, str]]:
    """The differences table's (unit, reference) pairs: at every k, from the largest, the
    default comparisons (arfm.bench.report.comparisons) between the methods at that k."""
    return [
        (f"{m}-k{k}", f"{ref}-k{k}")
        for k in sorted(ks, reverse=True)
        for m, ref in comparisons(methods)
    ]


def fewshot_tables(results: dict, methods, ks, suite: str) -> str:
    """The paper's layout: SR averaged over the noise levels per k and their average; then per
    k and noise level."""
    order = [str(k) for k in sorted(ks, reverse=True)]
    avg = cells(results, methods, ks)
    parts = [
        f"## Few-shot success rate on {suite}, averaged over {next(iter(pooled_noise(NOISE)))}\n",
        "Each method trains on the first k demonstrations of every task; the advantages the "
        "reinforced methods use are the whole dataset's (standardised per task over all its "
        "demonstrations), so they rank the k among all of them.\n",
        grid_table(avg, order, average="average", column_label=lambda k: f"{k}-shot"),
    ]
    header = ["method"] + [f"{k}-shot σ = {s:g}" for k in order for s in NOISE]
    rows = []
    for m in methods:
        row = [method_label(m)]
        for k in order:
            for s in NOISE:
                found = list(results.get(f"{m}-k{k}", {}).get(f"{s:g}", {}).values())
                row.append(pool(found).text() if found else "–")
        rows.append(row)
    parts += ["\n### Per k and noise level\n", markdown_table(header, rows)]
    return "\n".join(parts)


def plot_fewshot(path: Path, results: dict, methods, ks, suite: str) -> Path | None:
    """SR (mean over the noise levels, 95% interval) against k, one line per method."""
    found = cells(results, methods, ks)
    if not found:
        return None
    return plot_sr_vs_noise(
        path, found, f"few-shot, suite {suite}", xlabel="demonstrations per task k"
    )


class FewShot(Protocol):
    """Every method at every k of the preset's grid, on the preset's few-shot suite."""

    name = "fewshot"
    noise = NOISE

    def preset_suites(self, preset: BenchPreset) -> tuple[str, ...]:
        return (preset.fewshot_suite,)

    def units(self, cfg: BenchConfig) -> list[Entry]:
        return entries(shots(cfg.methods, cfg.scale.fewshot_k), cfg.methods)

    def episodes_per_task(self, preset: BenchPreset) -> int:
        """At least the largest k (the first k of a task are its k demonstrations)."""
        return max(preset.episodes_per_task, *preset.fewshot_k)

    def tables(self, cfg: BenchConfig, results: dict) -> str:
        """The few-shot tables and the plot of SR against k."""
        suite = cfg.suites[0]
        ks = cfg.scale.fewshot_k
        text = protocols.head(cfg) + fewshot_tables(results[suite], cfg.methods, ks, suite)
        path = plot_fewshot(Path(cfg.out) / "fewshot.png", results[suite], cfg.methods, ks, suite)
        if path is not None:
            text += f"\n\n![SR against k]({path.name})\n"
        text += difference_table(
            results, [suite], shot_comparisons(cfg.methods, ks), pooled_noise(NOISE),
            heading=f"Differences at each k ({suite})",
        )  # fmt: skip
        return text + protocols.diagnostics_table(cfg)
