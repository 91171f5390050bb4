"""`arfm bench --protocol sampling`: where the quality signal enters training.

The paper weights a uniformly drawn batch by softmax over its advantages. With the weights
concentrated on the good share of the frames, a batch of 64 trains on a few frames' worth of
gradient (ESS/B), and the oracle filter trained on fewer steps' worth of good frames stays
ahead. The other place for the signal is the sampler: draw frames in proportion to
exp(R* / T) (``arfm train --data.sampling advantage``; each task keeps its share of the frames),
so that every frame of a batch is a good one and the batch stays whole. The arms:

    references   fm, fm_oracle, rwr, arfm                 (the perturbation protocol's runs)
    sampling     fm + advantage sampling, episode unit, T in TEMPERATURES (fixed)
                 fm_adv, arfm_adv: the registry's sampler methods, episode unit, T chosen from
                 the data for the target effective share (both places at once for arfm_adv)
    conditioning recap: the RECAP-style baseline, the advantage as an input (an improvement
                 indicator, 1 at inference; guidance w = 1, the conditional model) on uniform
                 batches
    noise        sigma in {0, 0.2}
    suite        the bench preset's first suite

The reference arms have the names and settings of the other protocols' runs, so in the same
``--out`` as a perturbation bench they are not trained again. Each arm is one run folder per seed
with one evaluation JSON per noise level, like the other protocols. Outputs: ``tables.md`` (SR
per arm at both noise levels, the fraction of the oracle gap it closes, mean ESS/B of the batch
weights and the share of the frames the sampler draws from) and ``sampling.png``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench import protocols
from arfm.bench.protocol import Entry, FirstSuiteProtocol, Unit, entries
from arfm.bench.report import (
    difference_table,
    gap_ratio,
    markdown_table,
    mean_diagnostic,
    method_label,
    pool,
    pooled_noise,
)
from arfm.objectives.registry import get_method

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig

TEMPERATURES = (0.25, 0.5, 1.0)
NOISE = (0.0, 0.2)


@dataclass(frozen=True)
class Draw(Unit):
    """One arm: a method and how its frames are drawn (uniformly, as the paper, unless the arm or
    the method's own settings say otherwise)."""

    @property
    def setting_text(self) -> str:
        spec = get_method(self.method)
        own = dict(spec.data)  # a sampler method's own settings
        if spec.policy == "recap":
            return "uniform batches, conditioned on the improvement indicator"
        if own:
            return (
                f"advantage sampling, {own['sampling_unit']} unit, T {own['sampling_temperature']}"
            )
        if self.setting("data.sampling") != "advantage":
            return "uniform batches (reference)"
        unit, temperature = (self.setting(f"data.sampling_{k}") for k in ("unit", "temperature"))
        return f"advantage sampling, {unit} unit, T = {temperature:g}"


def draws() -> list[Draw]:
    out = [Draw(m, m) for m in ("fm", "fm_oracle", "rwr", "arfm")]
    for t in TEMPERATURES:
        sampler = (
            ("data.sampling", "advantage"),
            ("data.sampling_unit", "episode"),
            ("data.sampling_temperature", t),
        )
        out.append(Draw(f"fm-sample-episode-T{t:g}", "fm", sampler))
    out += [Draw(m, m) for m in ("fm_adv", "arfm_adv", "recap")]
    return out


def comparisons(names: list[str]) -> list[tuple[str, str]]:
    """(arm, reference) pairs of the differences table, among the arms that ran: every arm
    against fm; then the questions the protocol asks of the signal: the sampler against the
    batch weights (fm_adv − arfm), the data's temperature against each fixed one (fm_adv − T),
    both places against the sampler alone (arfm_adv − fm_adv), conditioning against sampling
    (recap − fm_adv) and ARFM's adaptive alpha against RWR's fixed one (arfm − rwr)."""
    ran = set(names)
    pairs = [(n, "fm") for n in names if n != "fm"] if "fm" in ran else []
    questions = [("fm_adv", "arfm")]
    questions += [("fm_adv", f"fm-sample-episode-T{t:g}") for t in TEMPERATURES]
    questions += [("arfm_adv", "fm_adv"), ("recap", "fm_adv"), ("arfm", "rwr")]
    return pairs + [q for q in questions if set(q) <= ran]


def gap_closed_at(results: dict, arm: str, sigma: float) -> float | None:
    """(arm - fm) / (fm_oracle - fm) at ``sigma``, each SR pooled over the seeds all three
    were evaluated with (a partial run's other seeds would compare different training seeds);
    None without such a seed or without a gap."""
    label = f"{sigma:g}"
    by = [results.get(name, {}).get(label, {}) for name in (arm, "fm", "fm_oracle")]
    seeds = sorted(set.intersection(*(set(b) for b in by)))
    if not seeds:
        return None
    ratio = gap_ratio(results, arm, seeds, [label])
    return None if math.isnan(ratio) else ratio


def sampling_table(results: dict, summaries: dict) -> str:
    """results: arm -> noise label -> {seed: result}; summaries: arm -> [summary per seed]."""
    header = ["arm", "method", "frames drawn", *(f"SR σ = {s:g}" for s in NOISE)]
    header += [*(f"gap closed σ = {s:g}" for s in NOISE), "ESS/B", "sampled share", "T"]
    rows = []
    for d in (d for d in draws() if d.name in results):  # the arms of the report
        cells = []
        for sigma in NOISE:
            found = list(results.get(d.name, {}).get(f"{sigma:g}", {}).values())
            cells.append(pool(found).text() if found else "–")
        for sigma in NOISE:
            gap = gap_closed_at(results, d.name, sigma)
            cells.append("–" if gap is None else f"{gap:+.2f}")
        for key in ("train/ess_frac", "train/sampled_frac", "train/sampling_temperature"):
            mean = mean_diagnostic(summaries, d.name, key)
            cells.append("–" if mean is None else f"{mean:.3g}")
        rows.append([d.name, method_label(d.method), d.setting_text, *cells])
    return (
        "## Where the quality signal enters: batch weights or the sampler\n\n"
        "SR in percent over all seeds' evaluation episodes with its 95% Wilson interval and ± the "
        "standard deviation between seeds; gap closed: (SR − SR_fm) / (SR_fm_oracle − SR_fm) of "
        "the pooled SRs; ESS/B: the batch weights' effective share (1 for uniform weights), "
        "sampled share: 1 / (N Σ p²), the share of the frames the sampler draws from (1 for "
        "uniform batches), both means over the last 10% of training and over seeds; T: the "
        "sampler's temperature (chosen from the data for a target share), mean over seeds (– where "
        "the training summaries record none, e.g. for uniform batches).\n\n"
        + markdown_table(header, rows)
    )


def plot_sampling(path: Path, results: dict) -> Path | None:
    """SR per arm at both noise levels (bars with 95% intervals)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = [d for d in draws() if results.get(d.name)]
    if not arms:
        return None
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(arms)), 3.6), dpi=120)
    width = 0.8 / len(NOISE)
    for j, sigma in enumerate(NOISE):
        xs, ys, lo, hi = [], [], [], []
        for i, d in enumerate(arms):
            found = list(results[d.name].get(f"{sigma:g}", {}).values())
            if not found:
                continue
            cell = pool(found)
            xs.append(i + (j - (len(NOISE) - 1) / 2) * width)
            ys.append(100 * cell.sr)
            lo.append(100 * (cell.sr - cell.ci[0]))
            hi.append(100 * (cell.ci[1] - cell.sr))
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=f"σ = {sigma:g}", color=f"C{j}")
    ax.set_xticks(range(len(arms)), [d.name for d in arms], rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


class Sampling(FirstSuiteProtocol):
    """The arms of --methods on the preset's first suite."""

    name = "sampling"
    noise = NOISE
    arm_tables = True  # its table lists the arms it has results of

    def units(self, cfg: BenchConfig) -> list[Entry]:
        return entries(draws(), cfg.methods)  # --methods splits the arms, as in the ablation

    def tables(self, cfg: BenchConfig, results: dict) -> str:
        """The sampling protocol's table and plot, for its one suite."""
        suite = cfg.suites[0]
        text = protocols.head(cfg) + f"Suite {suite}.\n\n"
        text += sampling_table(results[suite], protocols.run_summaries(cfg, suite))
        ran = [d.name for d in draws() if any(results[suite].get(d.name, {}).values())]
        text += difference_table(
            results, [suite], comparisons(ran), pooled_noise(NOISE),
            heading=f"Differences between arms ({suite})",
        )  # fmt: skip
        path = plot_sampling(Path(cfg.out) / "sampling.png", results[suite])
        if path is not None:
            text += f"\n\n![SR per arm]({path.name})\n"
        return text
