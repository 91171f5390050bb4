"""`arfm demo`: the whole pipeline on the embedded benchmark, in one folder, in minutes.

Collect a small quality-diverse Meta-World dataset, label it, train pi0_mini with fm, the oracle
reference fm_oracle, the recipe fm_adv and arfm (arfm.bench.presets.DEMO_METHODS), evaluate each
at two action-noise levels, and write report.md (the recipe against fm first, then the tables and
plots) and results.json. The stages are those of :mod:`arfm.bench.stages`: a re-run skips
finished ones.
"""

from __future__ import annotations

import time
from pathlib import Path

from arfm import config as cfg_io
from arfm.bench.parallel import Task, job_count, run_tasks
from arfm.bench.presets import RECIPE
from arfm.bench.report import (
    Cell,
    grid_table,
    method_label,
    noise_label,
    plot_sr_vs_noise,
    plot_training,
    pool,
)
from arfm.bench.stages import (
    PipelineConfig,
    check_pipeline,
    in_job,
    lam_text,
    read_log,
    say,
    stage_collect,
    stage_eval,
    stage_label,
    stage_train,
)
from arfm.eval.metrics import newcombe_interval
from arfm.io import atomic_write_json, atomic_write_text, check_writable
from arfm.locks import OutputLock
from arfm.objectives.registry import METHODS


def write_report(
    cfg: PipelineConfig, root: Path, evals: dict, labels: dict, seconds: float
) -> Path:
    cells = {m: {s: pool([r]) for s, r in by_noise.items()} for m, by_noise in evals.items()}
    noises = [f"{s:g}" for s in cfg.noise]
    plot_sr_vs_noise(root / "sr_vs_noise.png", cells, "pi0_mini on Meta-World (state mode)")
    logs = {m: read_log(root / "runs" / m) for m in evals}
    plot_training(root / "training.png", logs)
    alpha = {m: [r["train/alpha"] for r in rows if "train/alpha" in r] for m, rows in logs.items()}
    ess = {m: [r["train/ess_frac"] for r in rows] for m, rows in logs.items()}
    reinbot = [r for r in logs.get("reinbot", []) if "train/cond_rms" in r]
    temperature = {
        m: (rows[-1]["train/sampling_temperature"], rows[-1]["train/sampled_frac"])
        for m, rows in logs.items()
        if rows and "train/sampling_temperature" in rows[-1]
    }

    lead = lead_lines(cells)
    lines = [
        "# arfm demo report\n",
        *lead,
        f"Suite `{cfg.suite}`, tasks: {', '.join(cfg.tasks) or 'all'}. "
        f"{cfg.episodes_per_task} demonstrations per task from corrupted scripted experts; "
        f"pi0_mini (`{cfg.preset}` preset, **state observation mode**: the 39-dim Meta-World state "
        f"instead of camera images, to fit the demo's time budget on a CPU), {cfg.steps} training "
        f"steps per method, seed {cfg.seed}. Evaluation: {cfg.eval_episodes_per_task} episodes per "
        "task and noise level from fixed initial states disjoint from the demonstrations'. "
        "Success rate in percent, 95% Wilson interval in brackets.\n",
        grid_table(cells, noises, column_label=noise_label, average="mean over σ"),
        "Per task, pooled over σ:\n",
        grid_table(_per_task(evals, tasks := _tasks(evals)), tasks),
        "Methods: " + "; ".join(f"**{m}** — {METHODS[m].summary}" for m in evals) + ".\n",
        f"ARFM used λ = {lam_text(cfg)}. λ has units (loss² per unit of advantage); with the paper's "
        "5e-4 and these per-sample losses alpha* would sit at its floor and ARFM would be plain "
        "flow matching (docs/algorithm.md). Mean alpha* over training: "
        + ", ".join(f"{m} {sum(v) / len(v):.3g}" for m, v in alpha.items() if v)
        + "; mean ESS/B: "
        + ", ".join(f"{m} {sum(v) / len(v):.3f}" for m, v in ess.items() if v)
        + ".\n",
        *_sampling_lines(temperature),
        *_reinbot_lines(reinbot),
        "One training seed: the intervals cover evaluation episodes only, not the spread between "
        "training runs, which `arfm bench --seeds` measures. Read differences smaller than the "
        "intervals as no difference.\n",
        "![SR vs noise](sr_vs_noise.png)\n",
        "![training](training.png)\n",
        f"Dataset: {labels['n_episodes']} episodes, {labels['n_frames']} frames; reward components "
        f"used: {', '.join(labels['components']['used'])}; missing: "
        f"{', '.join(labels['components']['missing']) or 'none'}.\n",
        *_ranking_lines(labels),
        f"Wall time {seconds / 60:.1f} min. Raw numbers: `results.json`; configuration: "
        "`demo_config.json`.\n",
    ]
    path = root / "report.md"
    atomic_write_text(path, "\n".join(lines))
    for line in lead[1:]:  # the result, in the terminal too
        if line:
            say(line.removeprefix("- ").replace("**", "").strip())
    return path


def lead_lines(cells: dict[str, dict[str, Cell]], base: str = "fm") -> list[str]:
    """The report's first lines: every method's success rate pooled over tasks and noise levels
    against ``base``'s, the difference with its Newcombe interval, and whether RECIPE's and
    ``base``'s Wilson intervals are apart (nothing without ``base``)."""
    if base not in cells:
        return []
    pooled = {m: _pooled(by_noise.values()) for m, by_noise in cells.items()}
    ref = pooled[base]
    rows = []
    for method, cell in pooled.items():
        if method == base:
            continue
        lo, hi = newcombe_interval(cell.successes, cell.n, ref.successes, ref.n)
        rows.append(
            f"- **{method_label(method)}** {cell.text()} against {base} {ref.text()}: "
            f"{100 * (cell.sr - ref.sr):+.1f} points [{100 * lo:+.1f}, {100 * hi:+.1f}]"
        )
    lines = [
        "Success rate in percent over every task and noise level, 95% Wilson interval in "
        f"brackets; the difference from {base} with its 95% Newcombe interval:\n",
        *rows,
        "",
    ]
    if RECIPE in pooled:
        lines.append(_verdict(RECIPE, pooled[RECIPE], base, ref) + "\n")
    return lines


def _verdict(method: str, cell: Cell, base: str, ref: Cell) -> str:
    """Whether two pooled cells' Wilson intervals are apart, and which is above."""
    if cell.ci[0] > ref.ci[1]:
        return (
            f"**Resolved: {method} above {base}**, its whole interval above {base}'s (one "
            "training seed: the intervals cover the evaluation episodes, not the spread between "
            "training runs, which `arfm bench --seeds` measures)."
        )
    if ref.ci[0] > cell.ci[1]:
        return f"**Resolved: {base} above {method}**, its whole interval above {method}'s."
    return (
        f"**Not resolved:** the intervals of {method} and {base} overlap; read the difference "
        "as no difference."
    )


def _pooled(cells) -> Cell:
    cells = list(cells)
    return Cell(sum(c.successes for c in cells), sum(c.n for c in cells))


def _tasks(evals: dict) -> list[str]:
    """The evaluated tasks, in the evaluation's order."""
    found = (t for by_noise in evals.values() for r in by_noise.values() for t in r["eval/tasks"])
    return list(dict.fromkeys(found))


def _per_task(evals: dict, tasks: list[str]) -> dict[str, dict[str, Cell]]:
    """method -> task -> the task's episodes pooled over the noise levels."""
    return {
        m: {
            t: _pooled(
                Cell(sum(r["eval/tasks"][t]["successes"]), len(r["eval/tasks"][t]["successes"]))
                for r in by_noise.values()
                if t in r["eval/tasks"]
            )
            for t in tasks
        }
        for m, by_noise in evals.items()
    }


def _ranking_lines(labels: dict) -> list[str]:
    """How well the advantages that rwr, arfm (and reinbot's returns) train on rank the
    demonstrations, from the labeller's summary."""
    from arfm.rewards.profiles import ranking_figures

    r = labels["ranking"]
    per_task = "; ".join(f"{t} {ranking_figures(e)}" for t, e in r["per_task"].items())
    return [
        f"Reward preset `{labels['preset']['name']}`. How the episode mean of the standardised "
        "advantage ranks the demonstrations (Spearman rho against the corruption profile's "
        "quality rank, negative = right; AUC of successful over failed episodes; rho against "
        f"length over successful episodes, negative = right), mean over tasks: "
        f"{ranking_figures(r['mean'])}. Per task: {per_task}.\n"
    ]


def _sampling_lines(temperature: dict[str, tuple[float, float]]) -> list[str]:
    """The temperature advantage sampling chose from the data and the share of the frames it
    draws from (nothing without a sampler)."""
    if not temperature:
        return []
    chosen = ", ".join(
        f"{m} T = {t:.3g} (draws from {share:.2f} of the frames)"
        for m, (t, share) in temperature.items()
    )
    return [
        "Advantage sampling draws each episode in proportion to exp(mean R* / T), with T chosen "
        f"from the labels for a target share of the frames (docs/algorithm.md): {chosen}.\n"
    ]


def _reinbot_lines(rows: list[dict]) -> list[str]:
    """What the ReinboT run's log says about its return head and conditioning (nothing without
    one)."""
    if not rows:
        return []
    first, last = rows[0], rows[-1]
    return [
        "ReinboT's conditioning (RMS of the fused return encoding over the action tokens, "
        f"train/cond_rms) went from {first['train/cond_rms']:.3g} to "
        f"{last['train/cond_rms']:.3g} over training (0: the return does not reach the actions; "
        f"gate tanh(g) {last['train/gate']:.3g}); its expectile loss on the normalised "
        f"return-to-go from {first['train/rtg_loss']:.3g} to {last['train/rtg_loss']:.3g}.\n"
    ]


def run_demo(cfg: PipelineConfig) -> Path:
    root = Path(cfg.out)
    check_pipeline(cfg, root)  # every option, before anything is written
    check_writable(root, "the demo's outputs")
    with OutputLock(root, "arfm demo"):
        return _run_demo(cfg, root)


def _run_demo(cfg: PipelineConfig, root: Path) -> Path:
    started = time.perf_counter()
    atomic_write_json(root / "demo_config.json", cfg_io.to_dict(cfg))
    data = root / "data"
    stage_collect(cfg, data)
    labels = stage_label(cfg, data)
    jobs = job_count(cfg.jobs, len(cfg.methods))
    each = in_job(cfg, jobs)
    # every training before any evaluation: the two lanes stay busy to the end (the last
    # training's evaluation runs beside an earlier one's instead of alone)
    trains, evaluations = [], []
    for method in cfg.methods:
        run = root / "runs" / method
        trains.append(Task(f"train {method}", stage_train, (each, data, method, run)))
        after = (f"train {method}",)
        task = Task(f"eval {method}", stage_eval, (each, method, run, root / "eval"), after)
        evaluations.append(task)
    found = run_tasks(
        trains + evaluations, jobs, progress=cfg.progress, desc="trainings and evaluations"
    )
    evals = {m: found[f"eval {m}"] for m in cfg.methods}
    seconds = time.perf_counter() - started
    atomic_write_json(root / "results.json", {"config": cfg_io.to_dict(cfg), "eval": evals})
    return write_report(cfg, root, evals, labels, seconds)
