"""`arfm bench`: the paper's experiments (docs/benchmark.md): multi-task, action perturbation,
few-shot (:mod:`arfm.bench.fewshot`), continual learning (:mod:`arfm.bench.continual`), the
lambda / M ablation (:mod:`arfm.bench.ablation`), and where the quality signal enters training
(batch weights or the sampler, :mod:`arfm.bench.sampling`).

For every suite of a bench preset: one quality-diverse dataset (collected and labelled once);
for every (method, training seed): one pi0_mini run on it (reinbot: pi0_mini's ReinboT variant);
every run is evaluated at the noise levels the protocol needs (multitask: sigma = 0;
perturbation: 0 and 0.1 ... 0.3). The units of work are (suite, stage) for data and (suite,
method, seed, stage) for runs; each leaves a file, so a re-run does only what is missing and
``--dry_run`` lists what would run.

Tables (``tables.md``, the paper's layout): rows are methods; the multitask table has one column
per suite and their average; the perturbation table averages sigma in {0.1, 0.2, 0.3} per suite,
with the per-noise table beside it. Cells pool the evaluation episodes of all seeds (95% Wilson
interval) and show the spread between seeds.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from arfm import config as cfg_io
from arfm.bench import ablation, continual, fewshot, sampling, stages
from arfm.bench.parallel import Task, job_count, run_tasks
from arfm.bench.report import (
    grid_table,
    markdown_table,
    mean_diagnostic,
    method_label,
    noise_label,
    paired_seeds,
    plot_sr_vs_noise,
    pool,
    pool_seeds,
    read_result,
)
from arfm.data.episodes import COLLECTION_FILE
from arfm.data.labels import LABELS_FILE
from arfm.io import atomic_write_json, atomic_write_text, check_writable
from arfm.locks import OutputLock
from arfm.objectives.registry import METHOD_NAMES, check_methods

PROTOCOLS = ("multitask", "perturbation", "fewshot", "continual", "ablation", "sampling")
PERTURBATION_NOISE = (0.1, 0.2, 0.3)


@dataclass(frozen=True, kw_only=True)
class BenchPreset:
    """The scale of a bench run (built by keyword)."""

    suites: tuple[str, ...]
    """Suites, each trained and evaluated on its own."""
    episodes_per_task: int
    """Demonstrations collected per task."""
    image_size: int
    """Camera size of the datasets (for the image reward components)."""
    train_preset: str
    """Training preset of pi0_mini."""
    steps: int
    """Training steps per run."""
    lam: float
    """ARFM's lambda (10 for state-go / state-lgo: alpha* near 1 there; 1.0 for the demo-preset
    presets, alpha* about 0.5; see PipelineConfig.lam)."""
    eval_episodes_per_task: int
    """Evaluation episodes per task and noise level."""
    n_action_steps: int | None = None
    """Evaluation: actions executed per predicted chunk (none: the policy's own, 10)."""
    eval_max_steps: int | None = None
    """Evaluation: every episode's step limit (none: each task's own)."""
    tasks: tuple[str, ...] = ()
    """Restrict every suite to these tasks (empty: all)."""
    suite_tasks: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    """Restrict these suites to these tasks (over ``tasks``)."""
    fewshot_suite: str = "long"
    """The suite of the few-shot protocol (the paper: its long-horizon suite)."""
    fewshot_k: tuple[int, ...] = (10, 20, 30)
    """Demonstrations per task of the few-shot protocol."""
    continual: tuple[str, ...] = continual.SEQUENCES
    """Stage sequences of the continual protocol."""


BENCH_PRESETS: dict[str, BenchPreset] = {
    # For tests: seconds.
    "ci": BenchPreset(
        suites=("tiny",),
        episodes_per_task=3,
        image_size=32,
        train_preset="tiny",
        steps=6,
        lam=1.0,
        eval_episodes_per_task=2,
        eval_max_steps=40,  # a 6-step policy fails: its episodes would run to the 150-step limit
        fewshot_suite="tiny",
        fewshot_k=(1, 2),
        continual=("G2>G1+O1",),
        suite_tasks={"goal": ("door-unlock-v3",), "object": ("coffee-push-v3",)},
    ),
    # The demo's four goal tasks at the demo's scale, for several seeds.
    "state-goal4": BenchPreset(
        suites=("goal",),
        episodes_per_task=30,
        image_size=32,
        train_preset="demo",
        steps=1000,
        lam=1.0,
        eval_episodes_per_task=20,
        tasks=("door-lock-v3", "door-unlock-v3", "handle-press-v3", "handle-pull-v3"),
    ),
    # The comparison with the ranking reward: the full goal and object suites, 35 demonstrations
    # per task (5 per corruption profile), the bench training preset at the length its learning
    # curve chose (benchmarks/learning_curve.py), 20 evaluation episodes per task and seed: 480
    # per cell. lambda = 10 from training diagnostics only (results/bench/lambda_calibration.json):
    # (4e^2 - 2e) * sigma_L^2 / sigma_R of a calibration run, so that alpha* is on average RWR's
    # fixed alpha = 1 / beta = 1 and arfm vs rwr compares adaptive with fixed at equal strength.
    "state-go": BenchPreset(
        suites=("goal", "object"),
        episodes_per_task=35,
        image_size=32,
        train_preset="bench",
        steps=8000,
        lam=10.0,
        eval_episodes_per_task=20,
    ),
    # The few-shot, continual and ablation protocols (and a three-suite perturbation run): long,
    # goal and object, 35 demonstrations per task, the bench training preset at 2000 steps, where
    # the learning curve's oracle gap (29 points) is as wide as at 4000 or 8000, for a quarter of
    # the cost; 5 evaluation episodes per task and seed (a long episode that fails runs to its
    # step limit of up to 500: 80 episodes of `long` took 100 s in one process); n_action_steps
    # 5, which lifted every run over the preset's 10 on evaluation seed 1 (results/object-oracle/,
    # not the bench's states). Measured since: at 2000 steps rwr and arfm do not beat fm on goal
    # (arfm leads fm by 11.7 points at 4000 steps, trails by 4.6 at 2000; docs/results.md, "Ablation"), so
    # this preset resolves the oracle gap, not the weighted methods.
    "state-lgo": BenchPreset(
        suites=("long", "goal", "object"),
        episodes_per_task=35,
        image_size=32,
        train_preset="bench",
        steps=2000,
        lam=10.0,
        eval_episodes_per_task=5,
        n_action_steps=5,
    ),
    # One whole suite, state mode: about an hour on 2 CPU cores.
    "state-goal": BenchPreset(
        suites=("goal",),
        episodes_per_task=20,
        image_size=32,
        train_preset="demo",
        steps=1000,
        lam=1.0,
        eval_episodes_per_task=20,
    ),
    # The three disjoint suites, state mode: a few hours on 2 CPU cores.
    "state": BenchPreset(
        suites=("goal", "object", "long"),
        episodes_per_task=30,
        image_size=32,
        train_preset="demo",
        steps=2000,
        lam=1.0,
        eval_episodes_per_task=30,
    ),
}


def default_methods(protocol: str) -> tuple[str, ...]:
    """Every method; for the continual protocol all but the oracle filter, which is undefined
    where a stage's first k demonstrations of a task hold no clean or pauses episode (k = 2, 5)."""
    if protocol == "continual":
        return tuple(m for m in METHOD_NAMES if m != "fm_oracle")
    return METHOD_NAMES


@dataclass(frozen=True)
class BenchConfig:
    """One `arfm bench` invocation (every field is its option of the same name)."""

    protocol: Literal[PROTOCOLS]
    """Which experiment of the paper."""
    preset: Literal[tuple(BENCH_PRESETS)] = "state-goal"
    """Scale of the run (suites, demonstrations, training length, evaluation episodes)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds (comma-separated)."""
    out: str = "runs/bench"
    """Output folder (resumable: a re-run does only what is missing)."""
    methods: tuple[str, ...] = ()
    """Methods to compare, comma-separated (empty: every method; continual: all but fm_oracle, see default_methods; ablation, sampling: the arms of these methods); fm_oracle is the oracle reference, fm on the clean and pauses demonstrations."""
    workers: int = 2
    """Simulation, labelling and evaluation processes."""
    jobs: int = 0
    """Trainings (with their evaluations) run at once, each in its own process with cores / jobs threads and workers / jobs evaluation workers (0: one per core; 1: one after the other in this process); a small pi0_mini uses a second thread poorly (arfm.bench.parallel)."""
    progress: bool = True
    """Show progress bars."""
    lam: float | Literal["auto"] | None = None
    """ARFM's lambda instead of the preset's: a number, or auto (calibrated to target_ess); a run folder keeps the lambda it was trained with."""
    target_ess: float = 0.8
    """lam auto: the ESS fraction of softmax(alpha R) that an average batch gets."""
    suite: str | None = None
    """The one suite to run on, one of the preset's: ablation and sampling (none: the preset's first), fewshot (none: the preset's few-shot suite, long), multitask and perturbation (none: every suite of the preset; a suite at a time lets two processes, or sessions, take the suites in the order wanted)."""
    sequences: tuple[str, ...] = ()
    """continual: stage sequences instead of the preset's, comma-separated, e.g. L30>L15+G15,L10>L5+G5>L2+G2+O2 (suite letters L, G, O and demonstrations per task)."""
    arms: tuple[str, ...] = ()
    """Only these runs of the protocol, comma-separated, by the names --dry_run lists (e.g. fm-sample-episode-T0.5, arfm-lam0.5, rwr-k10; empty: every run of --methods), to run the ones that matter first or split a protocol between processes; not for continual. Tables list the others as missing."""

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"--protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        if self.preset not in BENCH_PRESETS:
            raise ValueError(
                f"unknown bench preset {self.preset!r}; presets: {', '.join(BENCH_PRESETS)}"
            )
        if not self.seeds:
            raise ValueError("--seeds needs at least one seed, e.g. 0,1,2")
        if self.jobs < 0:
            raise ValueError(f"--jobs must be >= 0 (0: one per core), got {self.jobs}")
        if not self.methods:
            object.__setattr__(self, "methods", default_methods(self.protocol))
        check_methods(self.methods)
        if self.sequences and self.protocol != "continual":
            raise ValueError("--sequences is an option of --protocol continual")
        if self.suite is not None:
            if self.protocol == "continual":
                raise ValueError(
                    "--suite is not an option of --protocol continual (its suites are those of "
                    "--sequences)"
                )
            if self.suite not in BENCH_PRESETS[self.preset].suites:
                raise ValueError(
                    f"--suite {self.suite}: preset {self.preset} has the suites "
                    f"{', '.join(BENCH_PRESETS[self.preset].suites)}"
                )
        for seq in self.stage_sequences if self.protocol == "continual" else ():
            continual.parse_sequence(seq)
        if self.arms:
            if self.protocol == "continual":
                raise ValueError(
                    "--arms is not an option of --protocol continual (see --sequences)"
                )
            known = [name for name, _, _ in self.all_units]
            unknown = [a for a in self.arms if a not in known]
            if unknown:
                raise ValueError(
                    f"--arms: {', '.join(unknown)} not among the {self.protocol} runs of these "
                    f"--methods: {', '.join(known)}"
                )

    @property
    def stage_sequences(self) -> tuple[str, ...]:
        """continual: the stage sequences of the run (--sequences, else the preset's)."""
        return self.sequences or BENCH_PRESETS[self.preset].continual

    @property
    def noise(self) -> tuple[float, ...]:
        if self.protocol == "ablation":
            return ablation.NOISE
        if self.protocol == "fewshot":
            return fewshot.NOISE
        if self.protocol == "sampling":
            return sampling.NOISE
        if self.protocol == "continual":
            return (continual.NOISE,)
        return (0.0,) if self.protocol == "multitask" else (0.0, *PERTURBATION_NOISE)

    @property
    def suites(self) -> tuple[str, ...]:
        """The suites of the run: --suite, else the preset's (ablation, sampling: its first;
        few-shot: the preset's few-shot suite; continual: those its sequences use)."""
        p = BENCH_PRESETS[self.preset]
        if self.protocol == "fewshot":
            return (self.suite or p.fewshot_suite,)
        if self.protocol == "continual":
            return tuple(continual.demands(self.stage_sequences))
        if self.protocol in ("ablation", "sampling"):
            return (self.suite,) if self.suite else p.suites[:1]
        return (self.suite,) if self.suite else p.suites

    @property
    def units(self) -> list[tuple[str, str, ablation.Arm | fewshot.Shot | sampling.Draw | None]]:
        """(name of the run folder, method, arm or None): what is trained per seed and suite
        (an arm sets its own pipeline options: ``arm.configure(base)``); --arms keeps some."""
        found = self.all_units
        return [u for u in found if u[0] in self.arms] if self.arms else found

    @property
    def all_units(
        self,
    ) -> list[tuple[str, str, ablation.Arm | fewshot.Shot | sampling.Draw | None]]:
        """The units of the protocol and --methods, before --arms."""
        # ablation, sampling: --methods keeps the arms of those methods (two processes can
        # share the arms of one run by disjoint --methods)
        if self.protocol == "ablation":
            return [(a.name, a.method, a) for a in ablation.arms() if a.method in self.methods]
        if self.protocol == "sampling":
            return [(d.name, d.method, d) for d in sampling.draws() if d.method in self.methods]
        if self.protocol == "fewshot":
            ks = BENCH_PRESETS[self.preset].fewshot_k
            return [(a.name, a.method, a) for a in fewshot.shots(self.methods, ks)]
        return [(m, m, None) for m in self.methods]

    @property
    def names(self) -> list[str]:
        return [name for name, _, _ in self.units]


def pipeline_config(cfg: BenchConfig, suite: str, seed: int) -> stages.PipelineConfig:
    """The stage settings of one (suite, seed)."""
    p = BENCH_PRESETS[cfg.preset]
    return stages.PipelineConfig(
        out=cfg.out,
        suite=suite,
        tasks=p.suite_tasks.get(suite, p.tasks),
        # few-shot: at least the largest k (the first k of a task are its k demonstrations)
        episodes_per_task=max(p.episodes_per_task, *p.fewshot_k)
        if cfg.protocol == "fewshot"
        else p.episodes_per_task,
        image_size=p.image_size,
        preset=p.train_preset,
        steps=p.steps,
        methods=cfg.methods,
        lam=p.lam if cfg.lam is None else cfg.lam,
        target_ess=cfg.target_ess,
        noise=cfg.noise,
        eval_episodes_per_task=p.eval_episodes_per_task,
        n_action_steps=p.n_action_steps,
        eval_max_steps=p.eval_max_steps,
        seed=seed,
        workers=cfg.workers,
        progress=cfg.progress,
    )


def continual_spec(cfg: BenchConfig) -> continual.Spec:
    return continual.Spec(
        root=Path(cfg.out),
        sequences=cfg.stage_sequences,
        methods=cfg.methods,
        seeds=cfg.seeds,
        base=functools.partial(pipeline_config, cfg),  # picklable: stages run in processes
        progress=cfg.progress,
    )


def plan(cfg: BenchConfig) -> list[dict]:
    """Every unit of work with its output file and whether it is done."""
    if cfg.protocol == "continual":
        return continual.plan(continual_spec(cfg))
    root = Path(cfg.out)
    items = []
    for suite in cfg.suites:
        data = root / "data" / suite
        needed = not suite_evaluated(cfg, suite)  # finished suites need no data (results/ copies)
        collected = (data / COLLECTION_FILE).is_file() or not needed
        items.append({"what": f"collect {suite}", "done": collected})
        items.append(
            {"what": f"label {suite}", "done": (data / LABELS_FILE).is_file() or not needed}
        )
        for method in cfg.names:
            for seed in cfg.seeds:
                run = run_dir(root, suite, method, seed)
                evaluated = all(
                    eval_path(root, suite, method, seed, s).is_file() for s in cfg.noise
                )
                items.append(
                    {
                        "what": f"train {suite} {method} seed {seed}",
                        "done": evaluated or stages.trained(run, BENCH_PRESETS[cfg.preset].steps),
                    }
                )
                for sigma in cfg.noise:
                    path = eval_path(root, suite, method, seed, sigma)
                    items.append(
                        {
                            "what": f"eval {suite} {method} seed {seed} noise {sigma:g}",
                            "done": path.is_file(),
                        }
                    )
    return items


def suite_evaluated(cfg: BenchConfig, suite: str) -> bool:
    """Whether every (unit, seed, noise) of the suite has its evaluation JSON."""
    root = Path(cfg.out)
    return all(
        eval_path(root, suite, name, seed, sigma).is_file()
        for name in cfg.names
        for seed in cfg.seeds
        for sigma in cfg.noise
    )


def run_dir(root: Path, suite: str, method: str, seed: int) -> Path:
    return root / "runs" / suite / method / f"seed{seed}"


def eval_path(root: Path, suite: str, method: str, seed: int, sigma: float) -> Path:
    return root / "eval" / suite / method / f"seed{seed}" / f"noise{sigma:g}.json"


def summary_path(root: Path, suite: str, method: str, seed: int) -> Path:
    return root / "eval" / suite / method / f"seed{seed}" / "train_summary.json"


SUMMARY_KEYS = (
    "train/loss_mean",
    "train/alpha",
    "train/ess_frac",
    "train/cond_rms",
    "train/sampled_frac",
)


def summarise_run(run: Path, path: Path) -> dict | None:
    """The small record of a training run kept beside its evaluations (and in results/): its
    length and, over the last 10% of its steps, the mean of each diagnostic it logged. Written
    once; None when the run has no log."""
    if path.is_file():
        return json.loads(path.read_text())
    if not (run / "train_log.jsonl").is_file():
        return None
    rows = stages.read_log(run)
    tail = rows[-max(1, len(rows) // 10) :]
    out = {
        "steps": rows[-1]["step"],
        "window": f"steps {tail[0]['step']}-{tail[-1]['step']}",
        "means": {k: sum(r[k] for r in tail) / len(tail) for k in SUMMARY_KEYS if k in tail[0]},
        "seconds_per_step_median": sorted(r["time/step_s"] for r in rows)[len(rows) // 2],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, out)
    return out


def check_bench(cfg: BenchConfig) -> None:
    """Every stage configuration of the run, built before any work (stages.check_pipeline)."""
    root = Path(cfg.out)
    if cfg.protocol == "continual":
        return continual.check(continual_spec(cfg))
    check_run_lengths(cfg)
    for suite in cfg.suites:
        for seed in cfg.seeds:
            base = pipeline_config(cfg, suite, seed)
            stages.check_pipeline(base, root)
            for _, _, arm in cfg.units:
                if arm is not None:
                    stages.train_config(arm.configure(base), root, arm.method, root)


def check_run_lengths(cfg: BenchConfig) -> None:
    """Stop where an evaluated unit trained another number of steps than the preset's (its
    train_summary.json says how many): a unit counts as done when its evaluations exist, so
    after a change of the preset's length its old evaluations would stand in the tables for runs
    of the new length. (Not for continual: its stage evaluations have no summary beside them.)"""
    if cfg.protocol == "continual":
        return
    root = Path(cfg.out)
    steps = BENCH_PRESETS[cfg.preset].steps
    other = []
    for suite in cfg.suites:
        for name in cfg.names:
            for seed in cfg.seeds:
                path = summary_path(root, suite, name, seed)
                if path.is_file():
                    trained = json.loads(path.read_text()).get("steps")
                    if trained is not None and trained != steps:
                        other.append(f"{suite} {name} seed {seed}: {trained}")
    if other:
        shown = ", ".join(other[:4]) + (f" and {len(other) - 4} more" if len(other) > 4 else "")
        raise ValueError(
            f"{len(other)} evaluated run(s) under {root / 'eval'} trained another number of "
            f"steps than preset {cfg.preset}'s {steps} ({shown}); their evaluations would stand "
            f"in the tables for {steps}-step runs. To train them to {steps} steps, move their "
            "evaluation JSONs and train_summary.json away (keep eval/SUITE/labels.json): the runs "
            "resume and are evaluated again; or use a new --out."
        )


def run_bench(cfg: BenchConfig) -> Path:
    """Train and evaluate what is missing, then write the tables. No lock on the whole --out:
    two benches with disjoint --methods may share it; each dataset, run folder and evaluation
    takes its own lock, so overlapping work meets a clear error instead of mixing."""
    started = time.perf_counter()
    check_bench(cfg)
    root = Path(cfg.out)
    check_writable(root, "the bench's outputs")
    if cfg.protocol == "continual":
        continual.run(continual_spec(cfg), cfg.jobs)
        return write_tables(cfg, time.perf_counter() - started)
    todo = []
    for suite in cfg.suites:
        if suite_evaluated(cfg, suite):
            stages.say(f"{suite}: every evaluation is there, nothing to collect or train")
            continue
        data = prepare_suite(cfg, suite)
        for name, method, arm in cfg.units:
            for seed in cfg.seeds:
                dc = pipeline_config(cfg, suite, seed)
                if arm is not None:
                    dc = arm.configure(dc)
                paths = {s: eval_path(root, suite, name, seed, s) for s in cfg.noise}
                if all(p.is_file() for p in paths.values()):
                    continue  # e.g. results/ copied into a fresh --out: no checkpoint needed
                rest = (data, method, run_dir(root, suite, name, seed),
                        summary_path(root, suite, name, seed), paths)  # fmt: skip
                todo.append((f"{suite} {name} seed {seed}", dc, rest))
    jobs = job_count(cfg.jobs, len(todo))
    tasks = [Task(key, run_unit, (stages.in_job(dc, jobs), *rest)) for key, dc, rest in todo]
    run_tasks(tasks, jobs, progress=cfg.progress, desc="trainings and evaluations")
    return write_tables(cfg, time.perf_counter() - started)


def prepare_suite(cfg: BenchConfig, suite: str) -> Path:
    """Collect (collection seed 0, whatever the training seeds) and label one suite's dataset
    under --out, unless it is there with the wanted labels, and record the label settings its
    runs train on. Returns the dataset's folder."""
    root = Path(cfg.out)
    data = root / "data" / suite
    base = pipeline_config(cfg, suite, cfg.seeds[0])
    stages.stage_collect(dataclasses.replace(base, seed=0), data)
    stages.label_suite(base, data, root / "eval" / suite)
    return data


def run_unit(
    dc: stages.PipelineConfig, data: Path, method: str, run: Path, summary: Path,
    paths: dict[float, Path],
) -> None:  # fmt: skip
    """Train one (suite, arm, seed) and evaluate it at every noise level (the lock keeps two
    benches sharing an --out from doing it twice)."""
    with OutputLock(next(iter(paths.values())).parent, "arfm bench (evaluation)"):
        stages.stage_train(dc, data, method, run)
        summarise_run(run, summary)
        stages.evaluate_run(dc, run, paths)


def load_results(cfg: BenchConfig) -> dict:
    """suite -> method -> noise label -> {seed: result} for every seed that has one (a partial
    run gives partial cells; :func:`missing_results` lists what is not there)."""
    root = Path(cfg.out)
    out: dict = {}
    for suite in cfg.suites:
        for method in cfg.names:
            for sigma in cfg.noise:
                found = {}
                for seed in cfg.seeds:
                    path = eval_path(root, suite, method, seed, sigma)
                    if path.is_file():
                        found[seed] = read_result(path)
                out.setdefault(suite, {}).setdefault(method, {})[f"{sigma:g}"] = found
    return out


def missing_results(cfg: BenchConfig) -> list[str]:
    """The (suite, method, seed) units of the plan with an evaluation missing, one line each."""
    root = Path(cfg.out)
    lines = []
    for suite in cfg.suites:
        for method in cfg.names:
            for seed in cfg.seeds:
                gone = [
                    f"{sigma:g}"
                    for sigma in cfg.noise
                    if not eval_path(root, suite, method, seed, sigma).is_file()
                ]
                if gone:
                    what = "" if len(gone) == len(cfg.noise) else f" noise {','.join(gone)}"
                    lines.append(f"{suite} {method} seed {seed}{what}")
    return lines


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
                _gap_ratio(by, m, seeds, noises),
                [_gap_ratio(by, m, [k], noises) for k in seeds],
            )
    return out


def _gap_ratio(by: dict, method: str, seeds: list, noises: list[str]) -> float:
    def sr(name: str) -> float:
        return pool([by[name][n][k] for n in noises for k in seeds]).sr

    gap = sr("fm_oracle") - sr("fm")
    return (sr(method) - sr("fm")) / gap if gap > 0 else float("nan")


def tables(cfg: BenchConfig, results: dict) -> str:
    suites = list(results)
    parts = [head(cfg)[:-1]]  # the parts are joined by newlines
    parts.append("Success rate in percent over all seeds' evaluation episodes, 95% Wilson interval in "
                 "brackets, ± the standard deviation between training seeds.\n")  # fmt: skip
    clean = {m: {s: pool(list(results[s][m]["0"].values())) for s in suites} for m in cfg.methods}
    parts += ["## Multi-task success rate (σ = 0)\n", grid_table(clean, suites, average="average")]
    gaps = {"σ = 0": gap_closed(results, suites, cfg.methods, ["0"])}
    if cfg.protocol == "perturbation":
        noisy = [f"{s:g}" for s in PERTURBATION_NOISE]
        avg = {
            m: {
                # a partial run pools the seeds evaluated at every noise level
                s: pool_seeds(
                    [
                        [results[s][m][n][k] for n in noisy]
                        for k in paired_seeds(results[s][m], noisy)
                    ]
                )
                for s in suites
            }
            for m in cfg.methods
        }
        parts += [
            "\n## Action perturbation, averaged over σ ∈ {0.1, 0.2, 0.3}\n",
            grid_table(avg, suites, average="average"),
        ]
        gaps["σ ∈ {0.1, 0.2, 0.3}"] = gap_closed(results, suites, cfg.methods, noisy)
    parts.append(gap_table(gaps))
    if cfg.protocol == "perturbation":
        for s in suites:
            per = {
                m: {n: pool(list(results[s][m][n].values())) for n in ["0", *noisy]}
                for m in cfg.methods
            }
            parts += [
                f"\n### {s}: per noise level\n",
                grid_table(per, ["0", *noisy], column_label=noise_label),
            ]
    return "\n".join(parts)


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


def run_summaries(cfg: BenchConfig, suite: str) -> dict[str, list[dict]]:
    """name -> the training summaries of its seeds that have one (:func:`summarise_run`)."""
    root = Path(cfg.out)
    out: dict[str, list[dict]] = {}
    for name in cfg.names:
        found = (
            summarise_run(run_dir(root, suite, name, seed), summary_path(root, suite, name, seed))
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


def ablation_tables(cfg: BenchConfig, results: dict) -> str:
    """The ablation's table and plots (arfm.bench.ablation), for its one suite."""
    root = Path(cfg.out)
    suite = cfg.suites[0]
    summaries = run_summaries(cfg, suite)
    base = pipeline_config(cfg, suite, cfg.seeds[0])
    lines = [
        head(cfg) + f"Suite {suite}.\n\n",
        ablation.ablation_table(base, results[suite], summaries),
    ]
    for grid in ("lambda", "iters"):
        path = ablation.plot_ablation(
            root / f"ablation_{grid}.png", results[suite], summaries, grid
        )
        if path is not None:
            lines.append(f"\n![{grid}]({path.name})\n")
    return "\n".join(lines)


def head(cfg: BenchConfig) -> str:
    return (
        f"# arfm bench: {cfg.protocol}, preset {cfg.preset}, seeds "
        f"{', '.join(map(str, cfg.seeds))}\n\n"
    )


def fewshot_report(cfg: BenchConfig, results: dict) -> str:
    """The few-shot tables and the plot of SR against k (arfm.bench.fewshot)."""
    suite = cfg.suites[0]
    ks = BENCH_PRESETS[cfg.preset].fewshot_k
    text = head(cfg) + fewshot.fewshot_tables(results[suite], cfg.methods, ks, suite)
    path = fewshot.plot_fewshot(
        Path(cfg.out) / "fewshot.png", results[suite], cfg.methods, ks, suite
    )
    if path is not None:
        text += f"\n\n![SR against k]({path.name})\n"
    return text + diagnostics_table(cfg)


def sampling_report(cfg: BenchConfig, results: dict) -> str:
    """The sampling protocol's table and plot (arfm.bench.sampling), for its one suite."""
    suite = cfg.suites[0]
    text = head(cfg) + f"Suite {suite}.\n\n"
    text += sampling.sampling_table(results[suite], run_summaries(cfg, suite))
    path = sampling.plot_sampling(Path(cfg.out) / "sampling.png", results[suite])
    if path is not None:
        text += f"\n\n![SR per arm]({path.name})\n"
    return text


def continual_report(cfg: BenchConfig) -> tuple[str, list[str], dict]:
    """The continual tables and plots (arfm.bench.continual), what is missing, the pooled SRs."""
    spec = continual_spec(cfg)
    results = continual.load(spec)
    text = head(cfg) + continual.tables(spec, results)
    for seq in spec.sequences:
        name = f"continual_{continual.folder(seq)}.png"
        if continual.plot(Path(cfg.out) / name, spec, results, seq) is not None:
            text += f"\n![{seq}]({name})\n"
    pooled = {
        seq: {
            m: {
                f"stage{i + 1}": {
                    suite: dataclasses.asdict(pool(list(found.values())))
                    for suite, found in by_suite.items()
                }
                for i, by_suite in by_stage.items()
            }
            for m, by_stage in by_m.items()
        }
        for seq, by_m in results.items()
    }
    return text, continual.missing(spec), pooled


def write_tables(cfg: BenchConfig, seconds: float | None) -> Path:
    root = Path(cfg.out)
    cfg = dataclasses.replace(cfg, arms=())  # the whole protocol's tables, whatever ran now
    if cfg.protocol == "continual":
        text, missing, summary = continual_report(cfg)
    else:
        results = load_results(cfg)
        if cfg.protocol == "ablation":
            text = ablation_tables(cfg, results)
        elif cfg.protocol == "fewshot":
            text = fewshot_report(cfg, results)
        elif cfg.protocol == "sampling":
            text = sampling_report(cfg, results)
        else:
            text = tables(cfg, results) + diagnostics_table(cfg)
        missing = missing_results(cfg)
        summary = {
            suite: {
                m: {n: dataclasses.asdict(pool(list(rs.values()))) for n, rs in by_n.items()}
                for m, by_n in by_m.items()
            }
            for suite, by_m in results.items()
        }
    if missing:
        text += (
            f"\n**Partial run**: evaluations missing for {len(missing)} unit(s); their cells "
            "pool the seeds that have one: " + "; ".join(missing) + ".\n"
        )
    if seconds is not None:
        text += f"\nWall time of this invocation: {seconds / 60:.1f} min.\n"
    atomic_write_text(root / "tables.md", text)
    atomic_write_json(root / "results.json", {"config": cfg_io.to_dict(cfg), "pooled": summary})
    if cfg.protocol == "perturbation":
        for suite, by_m in results.items():
            cells = {
                m: {n: pool(list(rs.values())) for n, rs in by_n.items() if rs}
                for m, by_n in by_m.items()
                if any(by_n.values())  # a partial run plots what it has
            }
            if not cells:
                continue
            plot_sr_vs_noise(root / f"sr_vs_noise_{suite}.png", cells, f"suite {suite}")
    return root / "tables.md"
