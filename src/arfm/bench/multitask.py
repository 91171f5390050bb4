"""`arfm bench --protocol multitask` and `--protocol perturbation`: every method on every suite.

    units  every method of the bench, as it is
    data   every suite of the preset (or --suite)
    noise  multitask: sigma = 0; perturbation: 0 and 0.1 ... 0.3

Tables (``tables.md``, the paper's layout): rows are methods; the multitask table has one column
per suite and their average; the perturbation table averages sigma in {0.1, 0.2, 0.3} per suite,
with the per-noise table beside it; both give the fraction of the oracle gap each method closes
and the training diagnostics. Cells pool the evaluation episodes of all seeds (95% Wilson
interval) and show the spread between seeds. Perturbation also plots SR against sigma per suite
(``sr_vs_noise_SUITE.png``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench import protocols
from arfm.bench.protocol import Protocol
from arfm.bench.report import (
    comparisons,
    difference_table,
    gap_ratio,
    grid_table,
    markdown_table,
    method_label,
    noise_label,
    paired_seeds,
    plot_sr_vs_noise,
    pool,
    pool_seeds,
)

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig

PERTURBATION_NOISE = (0.1, 0.2, 0.3)


class Multitask(Protocol):
    """Every method on every suite at sigma = 0."""

    name = "multitask"
    noisy: tuple[float, ...] = ()
    """The perturbed sigmas, evaluated beside sigma = 0 (none: the clean table only)."""

    @property
    def noise(self) -> tuple[float, ...]:
        return (0.0, *self.noisy)

    def tables(self, cfg: BenchConfig, results: dict) -> str:
        text = suite_tables(cfg, results, [f"{s:g}" for s in self.noisy])
        return text + protocols.diagnostics_table(cfg)


class Perturbation(Multitask):
    """Multitask at sigma = 0 and under action noise, with a plot of SR against sigma."""

    name = "perturbation"
    noisy = PERTURBATION_NOISE

    def tables(self, cfg: BenchConfig, results: dict) -> str:
        text = super().tables(cfg, results)
        plot_noise(Path(cfg.out), results)
        return text


def suite_tables(cfg: BenchConfig, results: dict, noisy: list[str]) -> str:
    """The success rates per suite at sigma = 0, and (``noisy``: the noise labels) averaged
    over the noisy levels and per level; the fraction of the oracle gap closed at each."""
    suites = list(results)
    parts = [protocols.head(cfg)[:-1]]  # the parts are joined by newlines
    parts.append("Success rate in percent over all seeds' evaluation episodes, 95% Wilson interval in "
                 "brackets, ± the standard deviation between training seeds.\n")  # fmt: skip
    clean = {m: {s: pool(list(results[s][m]["0"].values())) for s in suites} for m in cfg.methods}
    parts += ["## Multi-task success rate (σ = 0)\n", grid_table(clean, suites, average="average")]
    gaps = {"σ = 0": gap_closed(results, suites, cfg.methods, ["0"])}
    if noisy:
        avg = {m: {s: _noisy_cell(results[s][m], noisy) for s in suites} for m in cfg.methods}
        levels = ", ".join(noisy)
        parts += [
            f"\n## Action perturbation, averaged over σ ∈ {{{levels}}}\n",
            grid_table(avg, suites, average="average"),
        ]
        gaps[f"σ ∈ {{{levels}}}"] = gap_closed(results, suites, cfg.methods, noisy)
    parts.append(gap_table(gaps))
    settings = {"σ = 0": ["0"], **({f"σ ∈ {{{', '.join(noisy)}}}": noisy} if noisy else {})}
    parts.append(difference_table(results, suites, comparisons(cfg.methods), settings))
    for s in suites if noisy else ():
        per = {
            m: {n: pool(list(results[s][m][n].values())) for n in ["0", *noisy]}
            for m in cfg.methods
        }
        parts += [
            f"\n### {s}: per noise level\n",
            grid_table(per, ["0", *noisy], column_label=noise_label),
        ]
    return "\n".join(parts)


def plot_noise(root: Path, results: dict) -> None:
    """``sr_vs_noise_SUITE.png`` for every suite with a result (a partial run plots what it has)."""
    for suite, by_m in results.items():
        cells = {
            m: {n: pool(list(rs.values())) for n, rs in by_n.items() if rs}
            for m, by_n in by_m.items()
            if any(by_n.values())
        }
        if not cells:
            continue
        plot_sr_vs_noise(root / f"sr_vs_noise_{suite}.png", cells, f"suite {suite}")


def gap_closed(results: dict, suites: list[str], methods: tuple[str, ...], noises: list[str]):
    """(m - fm) / (fm_oracle - fm) of the SR pooled over ``noises`` and over the seeds that all
    three have, per suite; and per training seed (seed k of each method), for the spread."""
    out = {}
    for suite in suites:
        by = results[suite]
        if "fm" not in by or "fm_oracle" not in by:
            continue
        for m in methods:
            if m in ("fm", "fm_oracle"):
                continue
            seeds = sorted(
                set.intersection(
                    *(set(paired_seeds(by[x], noises)) for x in ("fm", "fm_oracle", m))
                )
            )
            if not seeds:
                continue

            out[(suite, m)] = (
                gap_ratio(by, m, seeds, noises),
                [gap_ratio(by, m, [k], noises) for k in seeds],
            )
    return out


def _noisy_cell(by_noise: dict, noisy: list[str]):
    """One method's SR on one suite pooled over ``noisy``, over the seeds evaluated at every one
    of them (a partial run's others are left out), each seed's SR its mean over them."""
    seeds = paired_seeds(by_noise, noisy)
    return pool_seeds([[by_noise[n][k] for n in noisy] for k in seeds], seeds)


def gap_table(gaps: dict) -> str:
    """The fraction of the oracle gap each method closes, per suite and noise setting."""
    rows = []
    for setting, by in gaps.items():
        for (suite, method), (pooled, per_seed) in by.items():
            finite = [v for v in per_seed if v == v]
            spread = f"{min(finite):+.2f} to {max(finite):+.2f}" if finite else "–"
            rows.append(
                [setting, suite, method_label(method), f"{pooled:+.2f}", spread, str(len(per_seed))]
            )
    if not rows:
        return ""
    return (
        "\n## Fraction of the oracle gap closed\n\n(SR_method − SR_fm) / (SR_fm_oracle − SR_fm), "
        "SRs pooled over the seeds all three have; 0 is fm, 1 the oracle filter. The range is "
        "over training seeds, pairing seed k of each method.\n\n"
        + markdown_table(["noise", "suite", "method", "gap closed", "per seed", "seeds"], rows)
    )
