"""`arfm bench --protocol ablation`: ARFM's sensitivity to lambda and to the bisection length M.

    arms   fm, rwr                           references (horizontal lines in the plots)
           arfm at lambda in the preset's ablation_lambdas   (default: the paper's grid around
                                             its 5e-4)
           arfm at lambda = auto, target ESS in its ablation_targets   (docs/algorithm.md)
           arfm at M in its ablation_iters   at the preset's lambda
    noise  sigma in {0, 0.2}
    suite  the bench preset's first suite

Each arm is trained and evaluated for every seed exactly as in the other protocols (one run folder
``runs/<suite>/<arm>/seed<k>``, one evaluation JSON per noise level, a training summary beside
them), so the run resumes per unit, ``--dry_run`` lists every grid point and ``--report_only``
rebuilds the tables from the JSONs. Arms that train with the very same configuration (at the
bench setting λ = 10 is a point of the λ grid and, as M = 20, of the M grid) share the first
one's run, shown in both rows. Outputs: ``tables.md`` (SR at both noise levels, mean alpha*
and ESS/B over the last 10% of training, per arm), ``ablation_lambda.png`` and
``ablation_iters.png`` (SR, alpha* and ESS/B against the grid, fm and rwr as reference lines).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench import protocols, stages
from arfm.bench.protocol import Entry, FirstSuiteProtocol, Unit, entries
from arfm.bench.report import (
    difference_table,
    markdown_table,
    mean_diagnostic,
    paired_seeds,
    points,
    pool,
    pooled_noise,
)

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig
    from arfm.bench.presets import BenchPreset

NOISE = (0.0, 0.2)


LAM, TARGET, ITERS_FIELD = (
    "objective.solver.lam",
    "objective.solver.target_ess",
    "objective.solver.iters",
)
"""The TrainConfig fields the arms vary."""


@dataclass(frozen=True)
class Arm(Unit):
    """One point of the ablation: a method and the solver settings it trains with (the bench's
    lambda unless the arm sets one)."""

    grid: str = ""
    """lambda, auto or iters (which plot the point belongs to); empty for the references."""
    same_as: str = ""
    """The earlier arm whose run this one is (the same training configuration); empty: its own."""

    @property
    def run(self) -> str:
        """The run folder (and results key) of the arm."""
        return self.same_as or self.name

    @property
    def lam(self) -> float | str | None:
        return self.setting(LAM)

    @property
    def target_ess(self) -> float | None:
        return self.setting(TARGET)

    @property
    def iters(self) -> int | None:
        return self.setting(ITERS_FIELD)


def arms(preset: BenchPreset) -> list[Arm]:
    """The references and the preset's grid points."""
    out = [Arm("fm", "fm"), Arm("rwr", "rwr")]
    out += [
        Arm(f"arfm-lam{lam:g}", "arfm", ((LAM, lam),), grid="lambda")
        for lam in preset.ablation_lambdas
    ]
    out += [
        Arm(f"arfm-auto{t:g}", "arfm", ((LAM, "auto"), (TARGET, t)), grid="auto")
        for t in preset.ablation_targets
    ]
    out += [
        Arm(f"arfm-M{m}", "arfm", ((ITERS_FIELD, m),), grid="iters") for m in preset.ablation_iters
    ]
    return out


def shared_arms(cfg: BenchConfig) -> list[Arm]:
    """The preset's arms (:func:`arms`), each that trains with the same TrainConfig as an earlier
    one marked as that one's run (``same_as``): one training, not two, of one configuration."""
    import dataclasses

    base = protocols.pipeline_config(cfg, cfg.suites[0], cfg.seeds[0])
    owners: dict[str, str] = {}
    out = []
    for arm in arms(cfg.scale):
        owner = owners.setdefault(_training_key(base, arm), arm.name)
        out.append(arm if owner == arm.name else dataclasses.replace(arm, same_as=owner))
    return out


def preset_arm(cfg: BenchConfig, grid: list[Arm]) -> str | None:
    """The run of the arm that trains arfm as the preset does (its λ, its M), against which the
    differences table sets the other arfm arms; None where no arm does."""
    base = protocols.pipeline_config(cfg, cfg.suites[0], cfg.seeds[0])
    wanted = _training_key(base, Arm("arfm", "arfm"))
    return next((a.run for a in grid if a.grid and _training_key(base, a) == wanted), None)


def _training_key(base: stages.PipelineConfig, arm: Arm) -> str:
    """The TrainConfig an arm trains with, as comparable text (its folders left out)."""
    import json

    from arfm import config as cfg_io

    train = stages.train_config(arm.configure(base), Path("data"), arm.method, Path("run"))
    return json.dumps(cfg_io.to_dict(train), sort_keys=True, default=str)


def paired_difference(results: dict, arm: str, ref: str = "fm") -> tuple[float, list] | None:
    """SR of ``arm`` minus SR of ``ref``, both noise levels pooled, per training seed that both
    have at every noise level (seed k against seed k: the same data order and initialisation),
    and the mean of those differences; None where no seed is shared."""
    labels = [f"{sigma:g}" for sigma in NOISE]
    common = sorted(
        set(paired_seeds(results.get(arm, {}), labels))
        & set(paired_seeds(results.get(ref, {}), labels))
    )
    if not common:
        return None
    per_seed = [
        pool([results[arm][n][k] for n in labels]).sr
        - pool([results[ref][n][k] for n in labels]).sr
        for k in common
    ]
    return sum(per_seed) / len(per_seed), per_seed


def difference_text(diff: tuple[float, list] | None) -> str:
    if diff is None:
        return "–"
    mean, per_seed = diff
    text = points(mean)
    if len(per_seed) > 1:
        text += " (" + " / ".join(points(d) for d in per_seed) + ")"
    return text


def ablation_rows(cfg, grid: list[Arm], results: dict, summaries: dict) -> list[list[str]]:
    """grid: the arms (:func:`arms`); results: arm -> noise label -> {seed: result}; summaries:
    arm -> [summary per seed]."""
    rows = []
    for arm in grid:
        cells = []
        for sigma in NOISE:
            found = list(results.get(arm.run, {}).get(f"{sigma:g}", {}).values())
            cells.append(pool(found).text() if found else "–")
        diff = None if arm.name == "fm" else paired_difference(results, arm.run)
        cells.append(difference_text(diff))
        for key in ("train/alpha", "train/ess_frac"):
            mean = mean_diagnostic(summaries, arm.run, key)
            cells.append("–" if mean is None else f"{mean:.3g}")
        if arm.grid == "lambda":
            setting = f"λ = {arm.lam:g}"
        elif arm.grid == "auto":
            setting = f"λ = auto, target ESS {arm.target_ess:g}"
        elif arm.grid == "iters":
            setting = f"M = {arm.iters} (λ = {stages.lam_text(cfg)})"
        else:
            setting = "reference"
        name = arm.name if not arm.same_as else f"{arm.name} (the run of {arm.same_as})"
        rows.append([name, setting, *cells])
    return rows


def ablation_table(cfg, grid: list[Arm], results: dict, summaries: dict) -> str:
    header = [
        "arm", "setting", *(f"SR σ = {s:g}" for s in NOISE), "Δ vs fm", "alpha*", "ESS/B",
    ]  # fmt: skip
    return (
        "## Ablation: λ and the bisection length M (arfm), fm and rwr as references\n\n"
        "SR in percent over all seeds' evaluation episodes with its 95% Wilson interval and ± the "
        "standard deviation between seeds; Δ vs fm: SR minus fm's, both noise levels pooled, "
        "training seed k against fm's seed k (points; the mean over the seeds both have, each "
        "seed's in parentheses); alpha* and ESS/B: mean over the last 10% of training and over "
        "seeds.\n\n" + markdown_table(header, ablation_rows(cfg, grid, results, summaries))
    )


REFERENCES = (("fm", ":"), ("rwr", "--"))
"""The reference arms and their line styles in every panel."""


def plot_ablation(
    path: Path, arms_: list[Arm], results: dict, summaries: dict, grid: str
) -> Path | None:
    """SR at both noise levels, alpha* and ESS/B against lambda (log axis) or M; fm and rwr as
    horizontal lines. The auto targets are in the table only (they have no lambda to plot at)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = [a for a in arms_ if a.grid == grid]
    x_of = (lambda a: a.lam) if grid == "lambda" else (lambda a: a.iters)
    if not any(results.get(a.run) for a in points):
        return None
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), dpi=120)
    for i, sigma in enumerate(NOISE):
        key = f"{sigma:g}"
        xs, ys, err = [], [], [[], []]
        for a in points:
            found = list(results.get(a.run, {}).get(key, {}).values())
            if found:
                cell = pool(found)
                x = x_of(a)  # the two noise levels side by side, a little apart
                xs.append(x * 1.15**i if grid == "lambda" else x + 0.2 * i)
                ys.append(100 * cell.sr)
                err[0].append(100 * (cell.sr - cell.ci[0]))  # the 95% Wilson interval
                err[1].append(100 * (cell.ci[1] - cell.sr))
        axes[0].errorbar(xs, ys, yerr=err, marker="o", color=f"C{i}", capsize=3,
                         label=f"arfm, σ = {sigma:g}")  # fmt: skip
        for ref, style in REFERENCES:
            found = list(results.get(ref, {}).get(key, {}).values())
            if found:
                axes[0].axhline(100 * pool(found).sr, color=f"C{i}", linestyle=style, alpha=0.7,
                                label=f"{ref}, σ = {sigma:g}")  # fmt: skip
    for ax, key, label in (
        (axes[1], "train/alpha", "alpha*"),
        (axes[2], "train/ess_frac", "ESS/B"),
    ):
        xs, ys = [], []
        for a in points:
            mean = mean_diagnostic(summaries, a.run, key)
            if mean is not None:
                xs.append(x_of(a))
                ys.append(mean)
        ax.plot(xs, ys, marker="o", label="arfm")
        for ref, style in REFERENCES:
            mean = mean_diagnostic(summaries, ref, key)
            if mean is not None:
                ax.axhline(mean, color="0.35", linestyle=style, alpha=0.8, label=ref)
        ax.set_ylabel(label)
        ax.legend(fontsize=6)
    for ax in axes:
        ax.set_xlabel("λ" if grid == "lambda" else "bisection iterations M")
        if grid == "lambda":
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (%), 95% interval")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


class Ablation(FirstSuiteProtocol):
    """The arms of --methods on the preset's first suite."""

    name = "ablation"
    noise = NOISE

    def units(self, cfg: BenchConfig) -> list[Entry]:
        # --methods keeps the arms of those methods (two processes can share the arms of one
        # run by disjoint --methods)
        return entries([a for a in shared_arms(cfg) if not a.same_as], cfg.methods)

    def tables(self, cfg: BenchConfig, results: dict) -> str:
        """The ablation's table and plots, for its one suite."""
        root = Path(cfg.out)
        suite = cfg.suites[0]
        summaries = protocols.run_summaries(cfg, suite)
        base = protocols.pipeline_config(cfg, suite, cfg.seeds[0])
        grid = shared_arms(cfg)
        lines = [
            protocols.head(cfg) + f"Suite {suite}.\n\n",
            ablation_table(base, grid, results[suite], summaries),
        ]
        ran = [a.run for a in grid if not a.same_as and any(results[suite].get(a.run, {}).values())]
        pairs = [(a, "fm") for a in ran if a != "fm"] if "fm" in ran else []  # every arm vs fm
        # and every other arfm arm vs the preset's arfm, which vs rwr (adaptive against fixed)
        preset = preset_arm(cfg, grid)
        if preset in ran:
            others = [a for a in ran if a not in ("fm", "rwr", preset)]
            pairs += [(a, preset) for a in others] + [(preset, "rwr")] * ("rwr" in ran)
        lines.append(
            difference_table(
                results, [suite], pairs, pooled_noise(NOISE), heading=f"Differences ({suite})"
            )
        )
        for kind in ("lambda", "iters"):
            path = plot_ablation(
                root / f"ablation_{kind}.png", grid, results[suite], summaries, kind
            )
            if path is not None:
                lines.append(f"\n![{kind}]({path.name})\n")
        return "\n".join(lines)
