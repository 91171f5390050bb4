"""`arfm bench --protocol continual`: sequential fine-tuning and what it forgets.

A sequence is written as in the paper, stages separated by ``>`` (``->`` works too), each stage
the suites it trains on, as a suite letter and k demonstrations per task joined by ``+``::

    L30>L15+G15        stage 1: the first 30 episodes of every long task
                       stage 2: the first 15 of every long task and of every goal task

For every (sequence, method, training seed) the stages are trained in order, each from the
previous stage's final weights (its EMA weights, the ones it was evaluated with) with a fresh
optimiser and the learning-rate schedule restarted, for the preset's number of steps; after each
stage every suite trained on so far is evaluated at σ = 0.1 (the paper's setting).

Data: one dataset per suite, collected with the preset's demonstrations per task (more where a
stage asks for more) and labelled once (the label settings kept in ``eval/SUITE/labels.json``, as
by every protocol, so a resumed sequence trains on the labels it began with); a stage's k
episodes of a task are its first k (nested, the same for every method and seed; the
collector's profile rotation mixes their qualities), and a stage with several suites
trains on one dataset merged from them (:mod:`arfm.data.merge`, under ``data/stages/``) that
carries each suite's own labels: one labelling per suite, shared by every stage that uses it.

Forgetting: a suite's SR right after the stage that first trains on it, against its SR after the
last stage. NBT of a suite is ``negative_backward_transfer([SR_i], [SR_i^T])`` and of a sequence
the same function over every suite first trained before the last stage (for the paper's
sequences, which add one suite per stage, that is its 1/(T-1) sum over stages); Avg SR is the
mean of every SR the sequence's table shows, as in the paper's table.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench import layout, protocols, scored, stages, twins
from arfm.bench.protocol import Protocol, Report
from arfm.bench.report import (
    Cell,
    cell_record,
    comparisons,
    markdown_table,
    method_label,
    method_style,
    points,
    pool,
    read_seeds,
)
from arfm.eval.metrics import negative_backward_transfer
from arfm.io import read_json_object
from arfm.objectives.registry import method_names

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig

NOISE = 0.1
_PART = re.compile(r"([A-Za-z])(-?\d+)")


@dataclass(frozen=True)
class Stage:
    """What one stage trains on: (suite name, k) per suite, in the order written."""

    parts: tuple[tuple[str, int], ...]

    @property
    def suites(self) -> tuple[str, ...]:
        return tuple(s for s, _ in self.parts)

    @property
    def text(self) -> str:
        from arfm.envs.suites import get_suite

        return "+".join(f"{get_suite(s).letter}{k}" for s, k in self.parts)


def parse_sequence(text: str) -> tuple[Stage, ...]:
    """``L30>L15+G15`` -> its stages; a ValueError naming the problem otherwise."""
    from arfm.envs.suites import suite_by_letter

    where = f"continual sequence {text!r}"
    raw = text.replace("->", ">").replace(" ", "")
    if not raw:
        raise ValueError(f"{where} is empty; write stages like L30>L15+G15")
    out = []
    for i, stage in enumerate(raw.split(">"), 1):
        if not stage:
            raise ValueError(f"{where}: stage {i} is empty (two '>' in a row, or one at an end)")
        parts = []
        for part in stage.split("+"):
            m = _PART.fullmatch(part)
            if not m:
                raise ValueError(
                    f"{where}: {part or 'an empty part'!r} in stage {i} is not a suite letter and "
                    "a number of demonstrations, e.g. L15"
                )
            letter, k = m.group(1), int(m.group(2))
            try:
                suite = suite_by_letter(letter.upper())
            except ValueError as err:
                raise ValueError(f"{where}: {err}") from None
            if k < 1:
                raise ValueError(f"{where}: {part!r} asks for {k} demonstrations per task; k >= 1")
            if suite.name in (s for s, _ in parts):
                raise ValueError(f"{where}: stage {i} names suite {letter} twice")
            parts.append((suite.name, k))
        out.append(Stage(tuple(parts)))
    if len(out) < 2:
        raise ValueError(f"{where} has one stage; forgetting needs two or more (e.g. L30>L15+G15)")
    return tuple(out)


def folder(sequence: str) -> str:
    """A sequence's folder name: ``L30>L15+G15`` -> ``L30_L15+G15``."""
    return "_".join(s.text for s in parse_sequence(sequence))


def demands(sequences) -> dict[str, int]:
    """suite -> the largest k any stage asks of it (its dataset holds at least that many)."""
    need: dict[str, int] = {}
    for seq in sequences:
        for stage in parse_sequence(seq):
            for suite, k in stage.parts:
                need[suite] = max(need.get(suite, 0), k)
    return need


def seen(stages_: tuple[Stage, ...], i: int) -> list[str]:
    """The suites trained on in stages 0..i, in the order first met (evaluated after stage i)."""
    out: list[str] = []
    for stage in stages_[: i + 1]:
        out += [s for s in stage.suites if s not in out]
    return out


def first_stage(stages_: tuple[Stage, ...]) -> dict[str, int]:
    """suite -> the stage that first trains on it."""
    out: dict[str, int] = {}
    for i, stage in enumerate(stages_):
        for s in stage.suites:
            out.setdefault(s, i)
    return out


# ----------------------------------------------------------------------------- paths
def stage_data(root: Path, stage: Stage) -> Path:
    """The dataset a stage trains on: its suite's own for one suite, a merge for several."""
    if len(stage.parts) == 1:
        return layout.data_dir(root, stage.suites[0])
    return layout.merged_dir(root, stage.text)


def run_dir(root: Path, sequence: str, method: str, seed: int, i: int) -> Path:
    return layout.stage_run_dir(root, folder(sequence), method, seed, i)


def eval_path(root: Path, sequence: str, method: str, seed: int, i: int, suite: str) -> Path:
    return layout.stage_eval_path(root, folder(sequence), method, seed, i, suite)


def summary_path(root: Path, sequence: str, method: str, seed: int, i: int) -> Path:
    return layout.stage_summary_path(root, folder(sequence), method, seed, i)


def chain_stages(spec: Spec) -> list[tuple[str, str, int, int]]:
    """Every (sequence, method, seed, stage index) of the run."""
    return [
        (seq, method, seed, i)
        for seq in spec.sequences
        for method in spec.methods
        for seed in spec.seeds
        for i in range(len(parse_sequence(seq)))
    ]


def stage_summaries(spec: Spec) -> list[tuple[str, Path]]:
    """Every stage's training summary path, with the stage it is of, as text."""
    return [
        (f"{seq} {method} seed {seed} stage {i + 1}", summary_path(spec.root, seq, method, seed, i))
        for seq, method, seed, i in chain_stages(spec)
    ]


# ----------------------------------------------------------------------------- work
@dataclass(frozen=True)
class Spec:
    """What the continual protocol needs of a bench configuration."""

    root: Path
    sequences: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    base: object
    """(suite, seed) -> the stages.PipelineConfig of that suite (preset's scale)."""
    progress: bool = True
    """Show progress bars (merging, and the bar over the stage sequences)."""


def stage_config(spec: Spec, stage: Stage, seed: int, init_from: str) -> stages.PipelineConfig:
    """Training settings of a stage: the first suite's, k where the stage trains on one
    dataset's first k (a merged stage holds exactly its k already), fine-tuned from init_from."""
    cfg = spec.base(stage.suites[0], seed)
    k = stage.parts[0][1] if len(stage.parts) == 1 else None
    train = (("data.episodes_per_task", k), ("run.init_from", init_from))
    return replace(cfg, train=(*cfg.train, *train), noise=(NOISE,))


def eval_config(spec: Spec, suite: str, seed: int) -> stages.PipelineConfig:
    return replace(spec.base(suite, seed), noise=(NOISE,))


def check(spec: Spec) -> None:
    """Every configuration the run builds, and datasets already there that are too small."""
    for suite, k in demands(spec.sequences).items():
        data = layout.data_dir(spec.root, suite)
        collected = _collected_per_task(data)
        if collected is not None and collected < k:
            raise ValueError(
                f"a stage asks for {k} demonstrations per {suite} task, but "
                f"{data} holds {collected}; use another --out"
            )
        stages.check_pipeline(collected_config(spec, suite, k), spec.root)
    for seq in spec.sequences:
        for stage in parse_sequence(seq):
            cfg = stage_config(spec, stage, spec.seeds[0], "")
            for method in spec.methods:
                stages.train_config(cfg, stage_data(spec.root, stage), method, spec.root)


def collected_config(spec: Spec, suite: str, k: int) -> stages.PipelineConfig:
    """A suite's collection: the preset's demonstrations per task, or more where a stage asks for
    more (labelled over all of them, so that a few-shot stage's advantages are standardised over a
    task's whole quality-diverse set, as with a real dataset of many demonstrations), or what is
    collected already where that is more still (each stage selects its first k)."""
    base = spec.base(suite, spec.seeds[0])
    collected = _collected_per_task(layout.data_dir(spec.root, suite)) or 0
    return replace(base, episodes_per_task=max(k, base.episodes_per_task, collected))


def _collected_per_task(data: Path) -> int | None:
    from arfm.data.episodes import COLLECTION_FILE

    path = data / COLLECTION_FILE
    if not path.is_file():
        return None
    return int(read_json_object(path)["episodes_per_task"])


def plan(spec: Spec) -> list[dict]:
    """Each suite's data, each merged stage dataset, then every chain's stages: the training
    and the evaluation on each suite seen so far."""
    from arfm.data.labels import LABELS_FILE

    items = []
    finished, scores = twins.Finished(spec.root), scored.Scores(spec.root)
    for suite in demands(spec.sequences):
        items += protocols.data_items(spec.root, suite)
    merged = {}
    for seq in spec.sequences:
        for stage in parse_sequence(seq):
            if len(stage.parts) > 1:
                merged[stage.text] = stage_data(spec.root, stage)
    for text, path in merged.items():
        items.append({"what": f"merge stage {text}", "done": (path / LABELS_FILE).is_file()})
    for seq in spec.sequences:
        stages_ = parse_sequence(seq)
        for method in spec.methods:
            for seed in spec.seeds:
                for i, stage in enumerate(stages_):
                    evals = [
                        eval_path(spec.root, seq, method, seed, i, s) for s in seen(stages_, i)
                    ]
                    run = run_dir(spec.root, seq, method, seed, i)
                    trained = stages.trained(run, spec.base(stage.suites[0], seed).steps)
                    done = trained or all(p.is_file() for p in evals)
                    item = {"what": f"train {seq} {method} seed {seed} stage {i + 1}", "done": done}
                    if not done:
                        before = "" if i == 0 else str(run_dir(spec.root, seq, method, seed, i - 1))
                        cfg = stage_config(spec, stage, seed, before)
                        config = stages.train_config(cfg, stage_data(spec.root, stage), method, run)
                        protocols.twin_item(item, finished, config)
                    items.append(item)
                    played = run if trained else item.get("twin")
                    for s, p in zip(seen(stages_, i), evals, strict=True):
                        what = f"eval {seq} {method} seed {seed} stage {i + 1} {s}"
                        evaluation = {"what": what, "done": p.is_file()}
                        cfg = eval_config(spec, s, seed)
                        protocols.copy_items([evaluation], scores, played, cfg, cfg.noise)
                        items.append(evaluation)
    return items


def prepare_data(spec: Spec) -> None:
    """Collect and label every suite the sequences use, then merge the multi-suite stages."""
    from arfm.data.chunks import Selection
    from arfm.data.labels import LABELS_FILE
    from arfm.data.merge import Source, merge_datasets
    from arfm.locks import OutputLock

    for suite, k in demands(spec.sequences).items():
        # the label record in eval/SUITE, as by every protocol; the stages' evaluations elsewhere
        cfg = collected_config(spec, suite, k)
        protocols.prepare_data(cfg, spec.root, suite, [layout.chains_eval_dir(spec.root)])
    for seq in spec.sequences:
        for stage in parse_sequence(seq):
            path = stage_data(spec.root, stage)
            if len(stage.parts) == 1 or (path / LABELS_FILE).is_file():
                continue
            with OutputLock(path, "arfm bench (stage dataset)", file=True):
                if not (path / LABELS_FILE).is_file():
                    import shutil

                    shutil.rmtree(path, ignore_errors=True)  # a merge cut short
                    stages.say(f"merging the stage dataset {stage.text}")
                    sources = [
                        Source(str(layout.data_dir(spec.root, s)), Selection(episodes_per_task=k))
                        for s, k in stage.parts
                    ]
                    merge_datasets(sources, path, progress=spec.progress)


def run(spec: Spec, jobs: int = 1, on_done: Callable[[str], None] | None = None) -> None:
    """Train and evaluate what is missing, stage after stage; the (sequence, method, seed)
    chains ``jobs`` at a time (arfm.bench.parallel; 0: one per core), ``on_done(key)`` after
    each chain."""
    from arfm.bench.parallel import Task, job_count, run_tasks

    prepare_data(spec)
    todo = []
    for seq in spec.sequences:
        stages_ = parse_sequence(seq)
        for method in spec.methods:
            for seed in spec.seeds:
                paths = [
                    {s: eval_path(spec.root, seq, method, seed, i, s) for s in seen(stages_, i)}
                    for i in range(len(stages_))
                ]
                if not all(p.is_file() for by in paths for p in by.values()):
                    todo.append((f"{seq} {method} seed {seed}", (seq, method, seed, paths)))
    jobs = job_count(jobs, len(todo))
    tasks = [Task(key, run_chain, (spec, jobs, *args)) for key, args in todo]
    run_tasks(tasks, jobs, progress=spec.progress, desc="stage sequences", on_done=on_done)


def run_chain(spec: Spec, jobs: int, seq: str, method: str, seed: int, paths: list[dict]) -> None:
    """One method and seed through one stage sequence: each stage fine-tuned from the last and
    every suite seen so far evaluated after it (a lock keeps two benches from doing it twice)."""
    from arfm.locks import OutputLock

    stages_ = parse_sequence(seq)
    with OutputLock(paths[0][stages_[0].suites[0]].parents[1], "arfm bench (continual)"):
        init = ""
        for i, stage in enumerate(stages_):
            run_ = run_dir(spec.root, seq, method, seed, i)
            cfg = stages.in_job(stage_config(spec, stage, seed, init), jobs)
            trained = stages.stage_train(cfg, stage_data(spec.root, stage), method, run_)
            protocols.summarise_run(run_, summary_path(spec.root, seq, method, seed, i), trained)
            init = str(run_)
            for suite, path in paths[i].items():
                if path.is_file():
                    continue
                stages.say(f"eval {seq} {method} seed {seed} stage {i + 1} on {suite}")
                evaluated = stages.in_job(eval_config(spec, suite, seed), jobs)
                stages.evaluate_run(evaluated, run_, {NOISE: path})


# ----------------------------------------------------------------------------- results
def load(spec: Spec) -> dict:
    """sequence -> method -> stage index -> suite -> {seed: result}."""
    out: dict = {}
    for seq in spec.sequences:
        stages_ = parse_sequence(seq)
        for method in spec.methods:
            for i in range(len(stages_)):
                for suite in seen(stages_, i):
                    paths = {k: eval_path(spec.root, seq, method, k, i, suite) for k in spec.seeds}
                    by_suite = out.setdefault(seq, {}).setdefault(method, {}).setdefault(i, {})
                    by_suite[suite] = read_seeds(paths)
    return out


def missing(spec: Spec) -> list[str]:
    """The (sequence, method, seed) chains with an evaluation missing, one line each."""
    lines = []
    for seq, by_method in load(spec).items():
        for method, by_stage in by_method.items():
            for seed in spec.seeds:
                gone = [
                    f"stage {i + 1} {s}"
                    for i, by_suite in by_stage.items()
                    for s, found in by_suite.items()
                    if seed not in found
                ]
                if gone:
                    lines.append(f"{seq} {method} seed {seed} ({', '.join(gone)})")
    return lines


def forgetting(stages_, by_stage: dict, seeds=None) -> tuple[dict[str, float], float | None]:
    """suite -> NBT, and the sequence's NBT, from the SRs pooled over ``seeds`` (all: None) that
    both of a suite's evaluations hold (a partial run's seeds differ between stages)."""
    pairs = suite_srs(stages_, by_stage, seeds)
    per_suite = {suite: negative_backward_transfer([a], [b]) for suite, (a, b) in pairs.items()}
    before, after = [a for a, _ in pairs.values()], [b for _, b in pairs.values()]
    total = negative_backward_transfer(before, after) if before else None
    return per_suite, total


def suite_srs(stages_, by_stage: dict, seeds=None) -> dict[str, tuple[float, float]]:
    """suite -> (SR right after the stage that first trains on it, SR after the last stage),
    for every suite first trained before the last stage, pooled over the ``seeds`` (all: None)
    that both evaluations hold; a suite without such a seed is left out."""
    last = len(stages_) - 1
    out = {}
    for suite, i in first_stage(stages_).items():
        if i == last:
            continue
        first, final = (by_stage.get(j, {}).get(suite, {}) for j in (i, last))
        both = set(first) & set(final) & (set(first) if seeds is None else set(seeds))
        a, b = _sr(first, both), _sr(final, both)
        if a is not None and b is not None:
            out[suite] = (a, b)
    return out


def _sr(found: dict, seeds) -> float | None:
    chosen = [r for s, r in found.items() if seeds is None or s in seeds]
    if not chosen:
        return None
    return pool(chosen).sr


def _std(values: list[float]) -> float | None:
    if len(values) < 2:
        return None
    mean = sum(values) / len(values)
    return (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5


def tables(spec: Spec, results: dict) -> str:
    """Per sequence the paper's layout (SR of each suite after each stage, NBT per suite first
    learned before the last stage, Avg SR), and the averages over sequences."""
    from arfm.envs.suites import get_suite

    parts = [
        "SR in percent at σ = 0.1 over all seeds' evaluation episodes, 95% Wilson interval, ± the "
        "standard deviation between training seeds. NBT (percentage points): max(0, the drop "
        "SR_i − SR_i^T of the pooled SRs), ± the standard deviation over seeds of each seed's "
        "drop, not clipped (a seed that gained counts below 0; with equal episodes per seed "
        "their mean is the pooled drop); Avg SR: the mean of the row's SR cells.\n"
    ]
    summary: dict[str, dict[str, list[float]]] = {}
    for seq in spec.sequences:
        stages_ = parse_sequence(seq)
        columns = [(i, s) for i in range(len(stages_)) for s in seen(stages_, i)]
        forgotten = [s for s, i in first_stage(stages_).items() if i < len(stages_) - 1]
        header = ["method"]
        header += [f"after {stages_[i].text}: {get_suite(s).letter}" for i, s in columns]
        header += [f"{get_suite(s).letter} NBT ↓" for s in forgotten] + ["Avg SR ↑"]
        rows = []
        for method in spec.methods:
            by_stage = results[seq][method]
            cells = [pool(list(by_stage[i][s].values())) for i, s in columns]
            row = [method_label(method)] + [c.text() for c in cells]
            per_suite, _ = forgetting(stages_, by_stage)
            per_seed = [suite_srs(stages_, by_stage, {k}) for k in spec.seeds]
            for s in forgotten:
                if s not in per_suite:
                    row.append("–")
                    continue
                # the spread of the drop itself, unclipped: its mean over seeds is the pooled
                # drop (equal episodes per seed) that the NBT point clips at 0
                std = _std([p[s][0] - p[s][1] for p in per_seed if s in p])
                spread = "" if std is None else f" ±{100 * std:.1f}"  # None: one seed
                row.append(f"{100 * per_suite[s]:.1f}{spread}")
                summary.setdefault(method, {}).setdefault("nbt", []).append(per_suite[s])
            present = [c for c in cells if c.n]
            avg = sum(c.sr for c in present) / len(present) if present else None
            row.append("–" if avg is None or len(present) < len(cells) else f"{100 * avg:.1f}")
            if avg is not None and len(present) == len(cells):
                summary.setdefault(method, {}).setdefault("sr", []).append(avg)
            rows.append(row)
        parts += [f"\n## {' → '.join(s.text for s in stages_)}\n", markdown_table(header, rows)]
    rows = []
    for method in spec.methods:
        got = summary.get(method, {})
        nbt, sr = got.get("nbt", []), got.get("sr", [])
        rows.append(
            [
                method_label(method),
                f"{100 * sum(nbt) / len(nbt):.1f}" if nbt else "–",
                f"{100 * sum(sr) / len(sr):.1f}" if len(sr) == len(spec.sequences) else "–",
            ]
        )
    parts += [
        "\n## Averages over the sequences\n\nAvg NBT: the mean of every suite NBT above; Avg SR: "
        "the mean of the sequences' Avg SR (the paper's last two columns).\n",
        markdown_table(["method", "Avg NBT ↓", "Avg SR ↑"], rows),
    ]
    return "\n".join(parts)


def _avg_sr(sr):
    """The Avg SR of a row: the mean of its cells' SRs (last axis)."""
    return sr.mean(axis=-1)


def difference_table(spec: Spec, results: dict) -> str:
    """Per sequence, each method's Avg SR and NBT minus fm's (and arfm's minus rwr's), with the
    95% interval of the seed bootstrap (arfm.eval.metrics.seed_bootstrap_statistic: training
    seeds paired, their episodes redrawn per cell), over the seeds both have in every cell."""
    import numpy as np

    from arfm.eval.metrics import seed_bootstrap_statistic

    pairs = comparisons(spec.methods)
    rows = []
    for seq in spec.sequences:
        stages_ = parse_sequence(seq)
        columns = [(i, s) for i in range(len(stages_)) for s in seen(stages_, i)]
        last = len(stages_) - 1
        drops = [
            (columns.index((i, s)), columns.index((last, s)))
            for s, i in first_stage(stages_).items()
            if i < last
        ]

        def nbt(sr, drops=drops):  # drops bound now: the sequence's (first, last) columns
            return np.mean([np.maximum(0.0, sr[..., a] - sr[..., b]) for a, b in drops], axis=0)

        for m, ref in pairs:
            by = {x: results[seq][x] for x in (m, ref)}
            seeds = sorted(set.intersection(*(set(by[x][i][s]) for x in by for i, s in columns)))
            if not seeds:
                continue
            cells = {
                x: [[(c.successes, c.n) for c in (pool([by[x][i][s][k]]) for i, s in columns)]
                    for k in seeds]
                for x in by
            }  # fmt: skip
            row = [seq, f"{method_label(m)} − {method_label(ref)}"]
            for stat in (_avg_sr, *((nbt,) if drops else ())):
                d, low, high = seed_bootstrap_statistic(cells[m], cells[ref], stat)
                row.append(f"{points(d)} [{points(low)}, {points(high)}]")
            rows.append([*row, *(["–"] if not drops else []), str(len(seeds))])
    if not rows:
        return ""
    return (
        "\n## Differences between methods\n\nThe first method's Avg SR and NBT minus the "
        "second's, in points, with the 95% percentile interval of a bootstrap over training "
        "seeds (seed k of both paired) and, within each, their episodes per cell; NBT ↓: a "
        "negative difference is less forgetting.\n\n"
        + markdown_table(["sequence", "difference", "Avg SR", "NBT", "seeds"], rows)
    )


def plot(path: Path, spec: Spec, results: dict, sequence: str) -> Path | None:
    """One panel per suite of the sequence: its SR after each stage that evaluates it, one line
    per method (95% intervals)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages_ = parse_sequence(sequence)
    suites = seen(stages_, len(stages_) - 1)
    if not any(
        found for by_stage in results[sequence].values() for s in by_stage.values()
        for found in s.values()
    ):  # fmt: skip
        return None
    fig, axes = plt.subplots(1, len(suites), figsize=(4 * len(suites), 3.4), dpi=120, squeeze=False)
    for ax, suite in zip(axes[0], suites, strict=True):
        for j, method in enumerate(spec.methods):
            xs, cells = [], []
            for i in range(len(stages_)):
                found = results[sequence][method].get(i, {}).get(suite, {})
                if found:
                    xs.append(i + 1)
                    cells.append(pool(list(found.values())))
            if not cells:
                continue
            ax.errorbar(
                xs,
                [100 * c.sr for c in cells],
                yerr=_yerr(cells),
                marker="o",
                capsize=3,
                color=f"C{j}",
                linestyle=method_style(method),
                label=method_label(method),
            )
        ax.set_title(f"{suite} tasks")
        ax.set_xticks(range(1, len(stages_) + 1), [s.text for s in stages_])
        ax.set_xlabel("after stage")
        ax.set_ylim(-2, 102)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate (%), σ = 0.1")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(" → ".join(s.text for s in stages_))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _yerr(cells: list[Cell]) -> list[list[float]]:
    return [
        [100 * (c.sr - c.ci[0]) for c in cells],
        [100 * (c.ci[1] - c.sr) for c in cells],
    ]


def pooled(results: dict) -> dict:
    """results.json's cells: :func:`load`'s, each seed's episodes pooled."""
    return {
        seq: {
            m: {
                f"stage{i + 1}": {
                    suite: cell_record(pool(list(found.values())))
                    for suite, found in by_suite.items()
                }
                for i, by_suite in by_stage.items()
            }
            for m, by_stage in by_m.items()
        }
        for seq, by_m in results.items()
    }


# ----------------------------------------------------------------------------- the protocol
class Continual(Protocol):
    """Stage sequences (--sequences, else the preset's): plans, runs and reports its chains."""

    name = "continual"
    noise = (NOISE,)
    cell = "one method after one stage, on one suite"

    def default_methods(self) -> tuple[str, ...]:
        """Every method but the oracle filter, which is undefined where a stage's first k
        demonstrations of a task hold no clean or pauses episode (k = 2, 5)."""
        return tuple(m for m in method_names() if m != "fm_oracle")

    def sequences(self, cfg: BenchConfig) -> tuple[str, ...]:
        """The stage sequences of the run (--sequences, else the preset's)."""
        return cfg.sequences or cfg.scale.continual

    def suites(self, cfg: BenchConfig) -> tuple[str, ...]:
        """The suites the sequences use."""
        return tuple(demands(self.sequences(cfg)))

    def check_options(self, cfg: BenchConfig) -> None:
        if cfg.suite is not None:
            raise ValueError(
                "--suite is not an option of --protocol continual (its suites are those of "
                "--sequences)"
            )
        for seq in self.sequences(cfg):
            parse_sequence(seq)
        if cfg.arms:
            raise ValueError("--arms is not an option of --protocol continual (see --sequences)")

    def spec(self, cfg: BenchConfig) -> Spec:
        return Spec(
            root=Path(cfg.out),
            sequences=self.sequences(cfg),
            methods=cfg.methods,
            seeds=cfg.seeds,
            base=functools.partial(
                protocols.pipeline_config, cfg
            ),  # picklable: stages run in processes
            progress=cfg.progress,
        )

    def plan(self, cfg: BenchConfig) -> list[dict]:
        return plan(self.spec(cfg))

    def check(self, cfg: BenchConfig) -> None:
        check(self.spec(cfg))

    def check_run_lengths(self, cfg: BenchConfig) -> None:
        """Stop where a stage's training summary records another length than the preset's."""
        protocols.refuse_other_lengths(cfg, stage_summaries(self.spec(cfg)))

    def run(self, cfg: BenchConfig, on_done: Callable[[str], None] | None = None) -> None:
        run(self.spec(cfg), cfg.jobs, on_done)

    def recorded(self, cfg: BenchConfig) -> tuple[list[Path], list[Path]]:
        """Every chain's stage summaries and stage evaluations that exist."""
        spec = self.spec(cfg)
        summaries = [path for _, path in stage_summaries(spec)]
        evaluations = [
            eval_path(spec.root, seq, method, seed, i, s)
            for seq, method, seed, i in chain_stages(spec)
            for s in seen(parse_sequence(seq), i)
        ]
        return [p for p in summaries if p.is_file()], [p for p in evaluations if p.is_file()]

    def report(self, cfg: BenchConfig) -> Report:
        """The continual tables and plots, what is missing, the pooled SRs."""
        spec = self.spec(cfg)
        results = load(spec)
        text = protocols.head(cfg) + tables(spec, results) + difference_table(spec, results)
        for seq in spec.sequences:
            name = f"continual_{folder(seq)}.png"
            if plot(Path(cfg.out) / name, spec, results, seq) is not None:
                text += f"\n![{seq}]({name})\n"
        return Report(text, missing(spec), pooled(results))
