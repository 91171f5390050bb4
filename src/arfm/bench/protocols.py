"""`arfm bench`: the paper's experiments (docs/benchmark.md), one protocol each
(:data:`arfm.bench.registry.PROTOCOLS`): multi-task and action perturbation
(:mod:`arfm.bench.multitask`), few-shot (:mod:`arfm.bench.fewshot`), continual learning
(:mod:`arfm.bench.continual`), the lambda / M ablation (:mod:`arfm.bench.ablation`), and where
the quality signal enters training (batch weights or the sampler, :mod:`arfm.bench.sampling`).

:func:`plan`, :func:`check_bench`, :func:`check_run_lengths`, :func:`run_bench` and
:func:`write_tables` do for any protocol what ``arfm bench`` does, each by the protocol's hook
(:class:`arfm.bench.protocol.Protocol`). The rest is the unit work those hooks do by default:
for every suite of the run one quality-diverse dataset (collected and labelled once); for every
(unit, training seed) one pi0_mini run on it (reinbot: pi0_mini's ReinboT variant), evaluated at
every noise level of the protocol. The units of work are (suite, stage) for data and (suite,
unit, seed, stage) for runs; each leaves a file (:mod:`arfm.bench.layout`), so a re-run does only
what is missing and ``--dry_run`` lists what would run.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from arfm import config as cfg_io
from arfm.bench import layout, provenance, scored, stages, twins
from arfm.bench.parallel import Task, job_count, run_tasks
from arfm.bench.report import (
    cell_record,
    markdown_table,
    mean_diagnostic,
    method_label,
    pool,
    read_seeds,
)
from arfm.data.episodes import COLLECTION_FILE
from arfm.data.labels import LABELS_FILE
from arfm.io import atomic_write_json, atomic_write_text, check_writable, read_json_object
from arfm.locks import OutputLock

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig


# ----------------------------------------------------------------------------- any protocol
def plan(cfg: BenchConfig) -> list[dict]:
    """Every unit of work with whether it is done (``--dry_run``)."""
    return cfg.definition.plan(cfg)


def check_bench(cfg: BenchConfig) -> None:
    """Every stage configuration of the run, built before any work (stages.check_pipeline)."""
    cfg.definition.check(cfg)


def check_run_lengths(cfg: BenchConfig) -> None:
    """Stop where evaluations under --out stand for runs of another length (``--report_only``
    checks this before it reads them)."""
    cfg.definition.check_run_lengths(cfg)


def run_bench(cfg: BenchConfig, keep: Path | None = None) -> Path:
    """Train and evaluate what is missing, then write the tables. No lock on the whole --out:
    two benches with disjoint --methods may share it; each dataset, run folder and evaluation
    takes its own lock, so overlapping work meets a clear error instead of mixing. With
    ``keep`` (--keep), what the tables read is copied there after every unit that finishes
    (:func:`copy_records`), so a long run whose --out is lost leaves its finished units in
    ``keep``."""
    started = time.perf_counter()
    check_bench(cfg)
    check_writable(Path(cfg.out), "the bench's outputs")
    whole = dataclasses.replace(cfg, arms=())  # as the --keep after the run copies
    on_done = None if keep is None else lambda key: copy_records(whole, keep)
    cfg.definition.run(cfg, on_done)
    return write_tables(cfg, time.perf_counter() - started)


def write_tables(cfg: BenchConfig, seconds: float | None, arms: bool = False) -> Path:
    """tables.md (the protocol's report, what is missing, the wall time) and results.json: of
    the whole protocol, whatever --arms ran now, unless ``arms`` (``--report_only --arms``: the
    tables of those arms alone, e.g. of a run that measures only some on purpose)."""
    root = Path(cfg.out)
    if not arms:
        cfg = dataclasses.replace(cfg, arms=())
    report = cfg.definition.report(cfg)
    text = report.text
    if report.missing:
        text += (
            f"\n**Partial run**: evaluations missing for {len(report.missing)} unit(s); their "
            "cells pool the seeds that have one: " + "; ".join(report.missing) + ".\n"
        )
    text += provenance.section(cfg, report.pooled, *cfg.definition.recorded(cfg))
    if seconds is not None:
        text += f"\nWall time of this invocation: {seconds / 60:.1f} min.\n"
    atomic_write_text(root / "tables.md", text)
    atomic_write_json(
        root / "results.json", {"config": cfg_io.to_dict(cfg), "pooled": report.pooled}
    )
    return root / "tables.md"


def check_keep(cfg: BenchConfig, dest: Path) -> None:
    """Refuse a --keep folder that is --out itself, or that holds the tables of another
    protocol, preset, suite or sequence (:func:`kept_config`): before any work, and again
    before each copy into it."""
    if Path(dest).resolve() == Path(cfg.out).resolve():
        raise ValueError(f"--keep {dest} is the bench's --out; name another folder")
    kept_config(cfg, dest)


def keep_results(cfg: BenchConfig, dest: Path, arms: bool = False) -> Path:
    """Copy what the protocol's tables read from --out into ``dest`` — its units' evaluation
    JSONs and training summaries (:meth:`Protocol.recorded`) and each suite's label record —
    and write the tables there: a small copy (no checkpoint, no dataset) that ``--report_only
    --out DEST`` rebuilds, e.g. the committed ``results/`` folder of a run. Files already in
    ``dest`` are kept unless the copy replaces them, and ``dest``'s tables go on covering what
    they covered (:func:`kept_config`). Returns ``dest``'s tables.md."""
    tables = kept_config(cfg, dest, arms)
    # the tables of the whole protocol read the whole protocol's files; --arms, those arms'
    copy_records(cfg if arms else dataclasses.replace(cfg, arms=()), dest)
    return write_tables(tables, None, arms=True)


def kept_config(cfg: BenchConfig, dest: Path, arms: bool = False) -> BenchConfig:
    """The configuration of ``dest``'s tables after a --keep of ``cfg`` into it: ``cfg``'s at
    ``dest``, with the seeds and --methods that ``dest``'s results.json already records joined
    in. Arms, for a protocol whose tables list the arms they have (sampling): a new ``dest``
    gets every arm, or with ``arms`` (``--report_only --arms``) those of ``cfg``; a ``dest`` of
    some arms gets those and ``cfg``'s (every arm where either has all). A long run kept one
    seed, method or arm at a time so adds each to the kept tables instead of narrowing them to
    the last one. A ``dest`` whose tables are of another protocol, preset, suite or stage
    sequence is refused."""
    cfg = dataclasses.replace(cfg, out=str(Path(dest)))
    path = Path(dest) / "results.json"
    if not path.is_file():
        keep_arms = arms and cfg.definition.arm_tables
        return cfg if keep_arms else dataclasses.replace(cfg, arms=())
    from arfm.bench.config import BenchConfig

    data = read_json_object(path)  # a damaged file is named as such
    try:
        recorded = cfg_io.from_dict(BenchConfig, data["config"])
        seeds = tuple(int(s) for s in recorded.seeds)
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(
            f"--keep {dest}: its results.json records no bench configuration this arfm reads "
            f"({err}); name another folder, or move that results.json away"
        ) from err
    theirs, ours = _table_shape(recorded), _table_shape(cfg)
    if theirs != ours:
        differ = "; ".join(f"{k} {theirs[k]}, not {ours[k]}" for k in ours if theirs[k] != ours[k])
        raise ValueError(
            f"--keep {dest} holds the tables of another run ({differ}); name another folder"
        )
    methods = (*recorded.methods, *(m for m in cfg.methods if m not in recorded.methods))
    if cfg.definition.arm_tables and recorded.arms and cfg.arms:
        both = (*recorded.arms, *(a for a in cfg.arms if a not in recorded.arms))
    else:
        both = ()
    return dataclasses.replace(
        cfg, seeds=tuple(sorted({*seeds, *cfg.seeds})), methods=methods, arms=both
    )


def _table_shape(cfg: BenchConfig) -> dict[str, str]:
    """What fixes the layout of a bench's tables: protocol, preset, suites, stage sequences."""
    return {
        "--protocol": cfg.protocol,
        "--preset": cfg.preset,
        "suites": ",".join(cfg.suites),
        "sequences": ",".join(cfg.sequences or cfg.scale.continual),
    }


def copy_records(cfg: BenchConfig, dest: Path) -> list[Path]:
    """Copy what the tables of ``cfg`` read from --out into ``dest`` (:func:`keep_results`),
    each file atomically and only where ``dest`` lacks it or holds other bytes; returns the
    files written."""
    import filecmp
    import shutil

    from arfm.io import atomic_write

    root = Path(cfg.out)
    check_keep(cfg, dest)
    summaries, evaluations = cfg.definition.recorded(cfg)
    records = sorted((root / "eval").glob(f"*/{stages.LABELS_RECORD}"))
    written = []
    for path in [*summaries, *evaluations, *records]:
        target = Path(dest) / path.relative_to(root)
        if target.is_file() and filecmp.cmp(path, target, shallow=False):
            continue
        atomic_write(target, lambda tmp, src=path: shutil.copyfile(src, tmp))
        written.append(target)
    return written


def head(cfg: BenchConfig) -> str:
    """The first line of tables.md: protocol, preset and seeds."""
    return (
        f"# arfm bench: {cfg.protocol}, preset {cfg.preset}, seeds "
        f"{', '.join(map(str, cfg.seeds))}\n\n"
    )


# ----------------------------------------------------------------------------- data
def pipeline_config(cfg: BenchConfig, suite: str, seed: int) -> stages.PipelineConfig:
    """The stage settings of one (suite, seed)."""
    p = cfg.scale
    return stages.PipelineConfig(
        out=cfg.out,
        suite=suite,
        tasks=p.suite_tasks.get(suite, p.tasks),
        episodes_per_task=cfg.definition.episodes_per_task(p),
        image_size=p.image_size,
        preset=p.train_preset,
        steps=p.steps,
        methods=cfg.methods,
        lam=p.lam if cfg.lam is None else cfg.lam,
        target_ess=p.target_ess if cfg.target_ess is None else cfg.target_ess,
        noise=cfg.noise,
        eval_episodes_per_task=p.eval_episodes_per_task,
        n_action_steps=p.n_action_steps,
        eval_max_steps=p.eval_max_steps,
        seed=seed,
        workers=cfg.workers,
        progress=cfg.progress,
    )


def data_items(root: Path, suite: str, needed: bool = True) -> list[dict]:
    """The plan's items of a suite's dataset (done too where it is not ``needed``)."""
    data = layout.data_dir(root, suite)
    return [
        {"what": f"collect {suite}", "done": (data / COLLECTION_FILE).is_file() or not needed},
        {"what": f"label {suite}", "done": (data / LABELS_FILE).is_file() or not needed},
    ]


def prepare_data(
    base: stages.PipelineConfig, root: Path, suite: str, also: Sequence[Path] = ()
) -> Path:
    """Collect (collection seed 0, whatever the training seeds) and label one suite's dataset
    under ``root`` as ``base`` says, unless it is there with the wanted labels, and record the
    label settings its runs train on (``also``: other eval folders of runs on these labels, see
    stages.suite_label_settings). Returns the dataset's folder."""
    data = layout.data_dir(root, suite)
    stages.stage_collect(dataclasses.replace(base, seed=0), data)
    stages.label_suite(base, data, layout.suite_eval_dir(root, suite), also)
    return data


def prepare_suite(cfg: BenchConfig, suite: str) -> Path:
    """:func:`prepare_data` at the run's settings for the suite."""
    return prepare_data(pipeline_config(cfg, suite, cfg.seeds[0]), Path(cfg.out), suite)


# ----------------------------------------------------------------------------- unit work
def plan_units(cfg: BenchConfig) -> list[dict]:
    """Each suite's data, then every (unit, seed): its training and its evaluations."""
    root = Path(cfg.out)
    finished, scores = twins.Finished(root), scored.Scores(root)
    items = []
    for suite in cfg.suites:
        # finished suites need no data (results/ copies)
        items += data_items(root, suite, needed=not suite_evaluated(cfg, suite))
        for name, method, unit in cfg.units:
            for seed in cfg.seeds:
                run = layout.run_dir(root, suite, name, seed)
                paths = {s: layout.eval_path(root, suite, name, seed, s) for s in cfg.noise}
                evaluated = all(p.is_file() for p in paths.values())
                trained = stages.trained(run, cfg.scale.steps)
                item = {"what": f"train {suite} {name} seed {seed}", "done": evaluated or trained}
                evals = [
                    {"what": f"eval {suite} {name} seed {seed} noise {s:g}", "done": p.is_file()}
                    for s, p in paths.items()
                ]
                if not evaluated:
                    dc = pipeline_config(cfg, suite, seed)
                    dc = unit.configure(dc) if unit is not None else dc
                    if not trained:
                        data = layout.data_dir(root, suite)
                        twin_item(item, finished, stages.train_config(dc, data, method, run))
                    played = run if trained else item.get("twin")
                    copy_items(evals, scores, played, dc, cfg.noise)
                items += [item, *evals]
    return items


def twin_item(item: dict, finished: twins.Finished, config) -> None:
    """Mark a plan's training ``item`` that a finished run under the --out holds already: the
    run will be linked from it, not trained (``item["twin"]``, its folder)."""
    twin = finished.twin(config)
    if twin is not None:
        item["twin"] = str(twin)
        item["what"] += f" (= {twin}: linked, not trained)"


def copy_items(
    items: list[dict], scores: scored.Scores, run: str | Path | None,
    cfg: stages.PipelineConfig, noise: Sequence[float],
) -> None:  # fmt: skip
    """Mark a plan's evaluation ``items`` (one per sigma of ``noise``, of the run whose last
    checkpoint will be ``run``'s: None where it is not trained yet) that an evaluation under the
    --out holds already: they will be copied, not played (``item["copy"]``, its file)."""
    if run is None or all(i["done"] for i in items):
        return
    digest = scores.digest(run)
    config = stages.runner_config(cfg, stages.policy_image_size(run))
    for item, sigma in zip(items, noise, strict=True):
        if not item["done"]:
            found = scores.find(digest, cfg.seed, dataclasses.replace(config, noise_std=sigma))
            if found is not None:
                item["copy"] = str(found)
                item["what"] += f" (= {found}: copied, not played)"


def suite_evaluated(cfg: BenchConfig, suite: str) -> bool:
    """Whether every (unit, seed, noise) of the suite has its evaluation JSON."""
    root = Path(cfg.out)
    return all(
        layout.eval_path(root, suite, name, seed, sigma).is_file()
        for name in cfg.names
        for seed in cfg.seeds
        for sigma in cfg.noise
    )


def check_units(cfg: BenchConfig) -> None:
    """Every (suite, seed)'s stage configuration, and every unit's training configuration."""
    root = Path(cfg.out)
    for suite in cfg.suites:
        for seed in cfg.seeds:
            base = pipeline_config(cfg, suite, seed)
            stages.check_pipeline(base, root)
            for _, _, unit in cfg.units:
                if unit is not None:
                    stages.train_config(unit.configure(base), root, unit.method, root)


def check_unit_lengths(cfg: BenchConfig) -> None:
    """Stop where an evaluated unit trained another number of steps than the preset's (its
    train_summary.json says how many): a unit counts as done when its evaluations exist, so
    after a change of the preset's length its old evaluations would stand in the tables for runs
    of the new length."""
    root = Path(cfg.out)
    refuse_other_lengths(cfg, [
        (f"{suite} {name} seed {seed}", layout.summary_path(root, suite, name, seed))
        for suite in cfg.suites for name in cfg.names for seed in cfg.seeds
    ])  # fmt: skip


def refuse_other_lengths(cfg: BenchConfig, summaries: Sequence[tuple[str, Path]]) -> None:
    """Raise where one of the (label, train_summary.json) ``summaries`` that exist records
    another training length than the preset's (:func:`check_unit_lengths`)."""
    root = Path(cfg.out)
    steps = cfg.scale.steps
    other = []
    for label, path in summaries:
        if path.is_file():
            trained = read_json_object(path).get("steps")
            if trained is not None and trained != steps:
                other.append(f"{label}: {trained}")
    if other:
        shown = ", ".join(other[:4]) + (f" and {len(other) - 4} more" if len(other) > 4 else "")
        raise ValueError(
            f"{len(other)} evaluated run(s) under {root / 'eval'} trained another number of "
            f"steps than preset {cfg.preset}'s {steps} ({shown}); their evaluations would stand "
            f"in the tables for {steps}-step runs. To train them to {steps} steps, move their "
            "evaluation JSONs and train_summary.json away (keep eval/SUITE/labels.json): the runs "
            "resume and are evaluated again; or use a new --out."
        )


def run_units(cfg: BenchConfig, on_done: Callable[[str], None] | None = None) -> None:
    """Prepare every suite not yet evaluated and train and evaluate its missing (unit, seed)
    runs, ``--jobs`` at a time (arfm.bench.parallel), ``on_done(key)`` after each."""
    root = Path(cfg.out)
    todo = []
    for suite in cfg.suites:
        if suite_evaluated(cfg, suite):
            stages.say(f"{suite}: every evaluation is there, nothing to collect or train")
            continue
        data = prepare_suite(cfg, suite)
        for name, method, unit in cfg.units:
            for seed in cfg.seeds:
                dc = pipeline_config(cfg, suite, seed)
                if unit is not None:
                    dc = unit.configure(dc)
                paths = {s: layout.eval_path(root, suite, name, seed, s) for s in cfg.noise}
                if all(p.is_file() for p in paths.values()):
                    continue  # e.g. results/ copied into a fresh --out: no checkpoint needed
                rest = (data, method, layout.run_dir(root, suite, name, seed),
                        layout.summary_path(root, suite, name, seed), paths)  # fmt: skip
                todo.append((f"{suite} {name} seed {seed}", dc, rest))
    jobs = job_count(cfg.jobs, len(todo))
    tasks = [Task(key, run_unit, (stages.in_job(dc, jobs), *rest)) for key, dc, rest in todo]
    run_tasks(tasks, jobs, progress=cfg.progress, desc="trainings and evaluations", on_done=on_done)


def run_unit(
    dc: stages.PipelineConfig, data: Path, method: str, run: Path, summary: Path,
    paths: dict[float, Path],
) -> None:  # fmt: skip
    """Train one (suite, arm, seed) and evaluate it at every noise level (the lock keeps two
    benches sharing an --out from doing it twice)."""
    with OutputLock(next(iter(paths.values())).parent, "arfm bench (evaluation)"):
        trained = stages.stage_train(dc, data, method, run)
        summarise_run(run, summary, machine=trained)  # the machine only of training done here
        stages.evaluate_run(dc, run, paths)


SUMMARY_KEYS = (
    "train/loss_mean",
    "train/alpha",
    "train/ess_frac",
    "train/cond_rms",
    "train/sampled_frac",
    "train/sampling_temperature",
)


def summarise_run(
    run: Path, path: Path, machine: bool = False, steps: int | None = None
) -> dict | None:
    """The small record of a training run kept beside its evaluations (and in results/): its
    length, over the last 10% of its steps the mean of each diagnostic it logged, the time of
    its steps (their median and their sum, without start-up and checkpoints), the machine that
    trained it (the run folder's record, twins.RECORD; where there is none and
    ``machine`` is set, by the process that has just trained it, this one's) and, for a run
    linked from its twin (arfm.bench.twins), the folder of the run that trained it. Written
    once; None when the run has no log, or, given ``steps``, no checkpoint at that length yet
    (a training in progress, e.g. while a --report_only reads the folder: its summary would
    stand for the finished run)."""
    if path.is_file():
        return read_json_object(path)
    if not (run / "train_log.jsonl").is_file():
        return None
    if steps is not None and not stages.trained(run, steps):
        return None
    rows = stages.read_log(run)
    tail = rows[-max(1, len(rows) // 10) :]
    times = [r["time/step_s"] for r in rows]
    out = {
        "steps": rows[-1]["step"],
        "window": f"steps {tail[0]['step']}-{tail[-1]['step']}",
        "means": {k: sum(r[k] for r in tail) / len(tail) for k in SUMMARY_KEYS if k in tail[0]},
        "seconds_per_step_median": sorted(times)[len(rows) // 2],
        "train_seconds": round(sum(times), 1),
    }
    record = twins.read_record(run)
    if record is not None and record.get("machine"):  # also for a run linked from its twin
        out["machine"] = record["machine"]
    elif machine:
        from arfm.machine import describe

        out["machine"] = describe()
    if (twin := twins.twin_of(run)) is not None:
        out["trained_in"] = twin
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, out)
    return out


# ----------------------------------------------------------------------------- unit results
def load_results(cfg: BenchConfig) -> dict:
    """suite -> unit name -> noise label -> {seed: result} for every seed that has one (a
    partial run gives partial cells; :func:`missing_results` lists what is not there)."""
    root = Path(cfg.out)
    out: dict = {}
    for suite in cfg.suites:
        for name in cfg.names:
            for sigma in cfg.noise:
                paths = {k: layout.eval_path(root, suite, name, k, sigma) for k in cfg.seeds}
                out.setdefault(suite, {}).setdefault(name, {})[f"{sigma:g}"] = read_seeds(paths)
    return out


def unit_records(cfg: BenchConfig) -> tuple[list[Path], list[Path]]:
    """The training summaries and evaluation JSONs of the (suite, unit, seed) runs of the plan
    that exist."""
    root = Path(cfg.out)
    summaries, evaluations = [], []
    for suite in cfg.suites:
        for name in cfg.names:
            for seed in cfg.seeds:
                summaries.append(layout.summary_path(root, suite, name, seed))
                evaluations += [layout.eval_path(root, suite, name, seed, s) for s in cfg.noise]
    return [p for p in summaries if p.is_file()], [p for p in evaluations if p.is_file()]


def missing_results(cfg: BenchConfig) -> list[str]:
    """The (suite, unit, seed) units of the plan with an evaluation missing, one line each."""
    root = Path(cfg.out)
    lines = []
    for suite in cfg.suites:
        for method in cfg.names:
            for seed in cfg.seeds:
                gone = [
                    f"{sigma:g}"
                    for sigma in cfg.noise
                    if not layout.eval_path(root, suite, method, seed, sigma).is_file()
                ]
                if gone:
                    what = "" if len(gone) == len(cfg.noise) else f" noise {','.join(gone)}"
                    lines.append(f"{suite} {method} seed {seed}{what}")
    return lines


def pooled(results: dict) -> dict:
    """results.json's cells: :func:`load_results`'s, each seed's episodes pooled."""
    return {
        suite: {
            m: {n: cell_record(pool(list(rs.values()))) for n, rs in by_n.items()}
            for m, by_n in by_m.items()
        }
        for suite, by_m in results.items()
    }


def run_summaries(cfg: BenchConfig, suite: str) -> dict[str, list[dict]]:
    """name -> the training summaries of its seeds that have one (:func:`summarise_run`)."""
    root = Path(cfg.out)
    out: dict[str, list[dict]] = {}
    for name in cfg.names:
        found = (
            summarise_run(
                layout.run_dir(root, suite, name, seed),
                layout.summary_path(root, suite, name, seed),
                steps=cfg.scale.steps,  # a run in progress beside this report: none yet
            )
            for seed in cfg.seeds
        )
        out[name] = [s for s in found if s is not None]
    return out


def diagnostics_table(cfg: BenchConfig) -> str:
    """Training diagnostics per method and suite (means over seeds of the runs' summaries)."""
    labels = {
        "train/loss_mean": "flow loss",
        "train/alpha": "alpha*",
        "train/ess_frac": "ESS/B",
        "train/cond_rms": "ReinboT cond_rms",
    }
    rows = []
    for suite in cfg.suites:
        summaries = run_summaries(cfg, suite)
        for method in cfg.names:
            if not summaries[method]:
                continue
            means = [mean_diagnostic(summaries, method, key) for key in labels]
            cells = ["–" if m is None else f"{m:.3g}" for m in means]
            rows.append([suite, method_label(method), str(len(summaries[method])), *cells])
    if not rows:
        return ""
    return (
        "\n## Training diagnostics (last 10% of each run's steps, mean over seeds)\n\n"
        + markdown_table(["suite", "method", "seeds", *labels.values()], rows)
    )
