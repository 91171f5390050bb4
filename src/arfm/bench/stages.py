"""The stages of the pipeline, shared by `arfm demo` and `arfm bench`.

    collect (scripted experts, quality-diverse)  ->  label (13 dense rewards, R*)
    ->  train pi0_mini (fm, rwr, arfm; reinbot: its ReinboT variant)
    ->  evaluate at several action-noise levels

Each stage leaves a file that marks it done (the dataset's collection record, its labels, a
final checkpoint, one evaluation JSON per noise level) and is skipped when that file exists:
interrupting a pipeline costs at most the stage it was in, and a training run resumes from its
last checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from arfm.bench.presets import (
    BENCH_LAM,
    BENCH_N_ACTION_STEPS,
    DEMO_METHODS,
    DEMO_STEPS,
    DEMO_TASKS,
)
from arfm.bench.report import read_result
from arfm.config import check_unique, differences
from arfm.core.settings import AlphaSolverConfig
from arfm.io import atomic_write_json, read_json_object
from arfm.objectives.registry import check_methods
from arfm.rewards.config import label_settings


@dataclass(frozen=True)
class PipelineConfig:
    """What the pipeline runs; the defaults are `arfm demo`'s (under 15 minutes on 2 CPU cores)."""

    out: str = "runs/demo"
    """Output folder (dataset, labels, runs, evaluations, report)."""
    suite: str = "goal"
    """Meta-World suite the demonstrations come from."""
    tasks: tuple[str, ...] = DEMO_TASKS
    """Tasks of the suite to use (empty = all of them)."""
    episodes_per_task: int = 30
    """Demonstrations collected per task (every corruption profile in turn)."""
    image_size: int = 32
    """Camera size of the dataset (the image reward components use it; the demo policy does not)."""
    preset: str = "bench"
    """Training preset (state mode; bench: flat learning rate and a warmed-up EMA, the settings of the bench and its learning curve)."""
    steps: int = DEMO_STEPS
    """Training steps per method."""
    methods: tuple[str, ...] = DEMO_METHODS
    """Methods to train and compare (fm_oracle: the oracle reference, fm on the clean and pauses demonstrations; arfm demo's report leads with fm_adv against fm when both are among them)."""
    lam: float | Literal["auto"] = BENCH_LAM
    """ARFM's lambda (units: loss^2 per advantage), or auto (calibrated over the run to target_ess, docs/algorithm.md); the default is the bench's calibration (arfm.bench.presets.BENCH_LAM)."""
    target_ess: float = AlphaSolverConfig.target_ess
    """lam auto: the ESS fraction of softmax(alpha R) that an average batch gets."""
    iters: int = AlphaSolverConfig.iters
    """M: Algorithm 1's bisection steps (arfm)."""
    noise: tuple[float, ...] = (0.0, 0.2)
    """Action-noise sigmas of the evaluation."""
    eval_episodes_per_task: int = 25
    """Evaluation episodes per task and noise level (fixed seeded initial states)."""
    n_action_steps: int | None = BENCH_N_ACTION_STEPS
    """Evaluation: actions executed per predicted chunk before the policy is asked again (none: the policy's own, 10 for pi0_mini's state presets)."""
    eval_max_steps: int | None = None
    """Evaluation: the step limit of every episode (none: each task's own, three times its clean expert's mean length)."""
    train: tuple[tuple[str, Any], ...] = ()
    """(dotted TrainConfig field, value) pairs applied last, over the preset's and these settings: what a bench unit trains differently (arfm.bench.protocol.Unit), e.g. ("data.sampling", "advantage") or ("run.init_from", run folder)."""
    seed: int = 0
    """Seed of collection, training and evaluation."""
    workers: int = 2
    """Processes for collection, labelling and evaluation."""
    jobs: int = 0
    """arfm demo: trainings and evaluations run at once, each in its own process with cores / jobs threads and workers / jobs evaluation workers (0: one per core; 1: one after the other in this process). A small pi0_mini uses a second thread poorly, so two side by side finish sooner (arfm.bench.parallel)."""
    progress: bool = True
    """Show progress bars."""

    def __post_init__(self) -> None:
        check_methods(self.methods, "methods")
        check_unique(self.methods, "methods")
        if any(not 0 <= s <= 1 for s in self.noise) or not self.noise:
            raise ValueError(f"noise must be sigmas in [0, 1], got {self.noise}")
        for name in ("episodes_per_task", "steps", "eval_episodes_per_task", "workers"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.jobs < 0:
            raise ValueError(f"jobs must be >= 0 (0: one per core), got {self.jobs}")
        for name in ("n_action_steps", "eval_max_steps"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be >= 1 (or unset), got {value}")


def in_job(cfg: PipelineConfig, jobs: int) -> PipelineConfig:
    """The settings of a stage run beside ``jobs - 1`` others (arfm.bench.parallel): no progress
    bar of its own (the parent shows one), its share of the evaluation workers."""
    if jobs == 1:
        return cfg
    return dataclasses.replace(cfg, progress=False, workers=max(1, cfg.workers // jobs))


def lam_text(cfg: PipelineConfig) -> str:
    """How reports name ARFM's lambda: the number, or auto with its target."""
    if cfg.lam == "auto":
        return f"auto (calibrated to an ESS fraction of {cfg.target_ess:g})"
    return f"{cfg.lam:g}"


QUIET = "ARFM_QUIET_STAGES"
"""Set in the processes of arfm.bench.parallel while their parent shows a progress bar, which
names the running stages and writes a line as each finishes: their own lines would break it."""


def say(msg: str) -> None:
    if not os.environ.get(QUIET):
        print(f"[arfm] {msg}", flush=True)


def stage_collect(cfg: PipelineConfig, data: Path) -> None:
    from arfm.data.episodes import COLLECTION_FILE
    from arfm.envs.collect import collect

    if (data / COLLECTION_FILE).is_file():
        check_collection(cfg, data)
        say(f"dataset: reusing {data}")
        return
    say(
        f"collecting {cfg.episodes_per_task} episodes x {len(cfg.tasks) or 'all'} tasks of suite {cfg.suite}"
    )
    collect(collect_config(cfg, data))


def check_collection(cfg: PipelineConfig, data: Path) -> None:
    """Refuse to reuse a finished collection in ``data`` that was made with other settings
    (suite, tasks, demonstrations per task, seed, camera size) than ``cfg`` asks for: the runs
    would train on other data than their configuration says, silently."""
    from arfm.data.episodes import COLLECTION_FILE
    from arfm.envs.suites import resolve_tasks

    record = read_json_object(data / COLLECTION_FILE)
    wanted = {
        "suite": cfg.suite,
        "tasks": list(resolve_tasks(cfg.suite, cfg.tasks or None)),
        "episodes per task": cfg.episodes_per_task,
        "seed": cfg.seed,
        "image size": cfg.image_size,
    }
    found = {
        "suite": record.get("suite"),
        "tasks": [t.get("name") for t in record.get("tasks", [])],
        "episodes per task": record.get("episodes_per_task"),
        "seed": record.get("seeds", {}).get("seed"),
        "image size": record.get("image_size"),
    }
    differ = [f"{k} {found[k]} (asked: {wanted[k]})" for k in wanted if found[k] != wanted[k]]
    if differ:
        raise ValueError(
            f"{data} holds a collection made with other settings: {'; '.join(differ)}. Give "
            "another --out, or move the output folder away (its runs were trained on that "
            "dataset) to start anew"
        )


def collect_config(cfg: PipelineConfig, data: Path):
    from arfm.envs.collect import CollectConfig

    return CollectConfig(
        suite=cfg.suite,
        out=str(data),
        episodes_per_task=cfg.episodes_per_task,
        tasks=cfg.tasks or None,
        image_size=cfg.image_size,
        workers=cfg.workers,
        seed=cfg.seed,
        overwrite=data.exists(),  # only an unfinished collection can be here
        progress=cfg.progress,
    )


def check_pipeline(cfg: PipelineConfig, root: Path) -> None:
    """Build every configuration the stages will build, before the first stage runs: a bad
    option (preset, suite, tasks, lambda, noise, ...) fails here, before any work and before
    anything is written."""
    from arfm.data.episodes import COLLECTION_FILE
    from arfm.envs.suites import resolve_tasks

    try:
        resolve_tasks(cfg.suite, cfg.tasks or None)
    except ValueError as err:
        raise ValueError(
            f"{err}; give --tasks of suite {cfg.suite!r} (an empty --tasks '' takes all of them)"
        ) from None
    collect_config(cfg, root / "data")
    if (root / "data" / COLLECTION_FILE).is_file():
        check_collection(cfg, root / "data")
    for method in cfg.methods:
        policy = train_config(cfg, root / "data", method, root / "runs" / method).policy
        horizon = getattr(policy, "horizon", None)  # pi0_mini's; a LeRobot policy checks its own
        if None not in (cfg.n_action_steps, horizon) and cfg.n_action_steps > horizon:
            raise ValueError(
                f"--n_action_steps {cfg.n_action_steps} exceeds the horizon of preset "
                f"{cfg.preset}'s policy ({horizon} actions per chunk); give at most {horizon}"
            )
    runner_config(cfg)


def label_config(cfg: PipelineConfig, settings: dict | None = None):
    """The LabelConfig of this stage: today's defaults, or the label-deciding ``settings`` a
    suite's runs began with (:func:`label_settings`; how the labeller runs is ``cfg``'s)."""
    from arfm.config import from_dict
    from arfm.rewards.config import LabelConfig

    base = LabelConfig() if settings is None else from_dict(LabelConfig, settings)
    return dataclasses.replace(base, workers=cfg.workers, progress=cfg.progress)


def wanted_label_settings(cfg: PipelineConfig, settings: dict | None = None) -> dict:
    """The label-deciding settings this stage labels with (:func:`label_settings` of
    :func:`label_config`)."""
    from arfm.config import to_dict

    return label_settings(to_dict(label_config(cfg, settings)))


def stale_label_settings(
    cfg: PipelineConfig, data: Path, settings: dict | None = None
) -> list[str] | None:
    """The label-deciding settings in which ``data``'s labels differ from the ones this stage
    writes (dotted names; [] when they match), or None when it has no valid labels."""
    from arfm.data.labels import LabelTable

    try:
        found = label_settings(LabelTable.load(data).metadata.get("config", {}))
    except (FileNotFoundError, ValueError):
        return None
    return differences(found, wanted_label_settings(cfg, settings))


def stage_label(cfg: PipelineConfig, data: Path, settings: dict | None = None) -> dict:
    """Label ``data`` unless its labels have the wanted settings (today's, or ``settings``)."""
    from arfm.data.labels import SUMMARY_FILE
    from arfm.rewards.labeller import label_dataset

    wanted = label_config(cfg, settings)
    reuse = stale_label_settings(cfg, data, settings) == []
    if reuse:
        say("labels: reusing")
    else:  # none, stale, or labelled with other settings (e.g. an earlier default preset)
        say(f"labelling every frame (reward preset {wanted.reward.preset}: 13 dense components, "
            "return-to-go, R*)")  # fmt: skip
        label_dataset(data, wanted)
    return read_json_object(data / SUMMARY_FILE)


class StaleLabels(ValueError):
    """A suite evaluated on labels of unknown settings other than today's."""


LABELS_RECORD = "labels.json"
"""In OUT/eval/SUITE: the label settings the suite's runs train on, written with its labels and
kept with its evaluations (so in a results/ copy too)."""


def has_results(folder: Path) -> bool:
    """Whether ``folder`` holds a finished run's JSON (an evaluation or a training summary)."""
    return folder.is_dir() and any(p.name != LABELS_RECORD for p in folder.rglob("*.json"))


def suite_label_settings(
    base: PipelineConfig, data: Path, evaluated: Path, also: Sequence[Path] = ()
) -> dict | None:
    """The label settings a suite's runs train on: those its record says it began with (a
    suite keeps them, as a run folder keeps its lambda, so an arfm upgrade that changes the
    default reward does not mix old and new advantages in one table), else today's (None).
    A suite evaluated before the record existed (results under ``evaluated`` or under one of
    ``also``, OUT/eval folders of runs that trained on its labels, e.g. the continual
    protocol's), whose dataset here is labelled with other settings than today's, is refused:
    what its runs trained on is not known for sure."""
    record = evaluated / LABELS_RECORD
    if record.is_file():
        settings = read_json_object(record)["settings"]
        today = wanted_label_settings(base)
        changed = differences(settings, today)
        if changed:
            say(
                f"labels: as the suite's runs began ({record}), not today's default "
                f"(differs in {', '.join(changed)})"
            )
        return settings
    changed = stale_label_settings(base, data)
    found = next((d for d in (evaluated, *also) if has_results(d)), None)
    if changed and found is not None:
        raise StaleLabels(
            f"{data} is labelled with other settings than this arfm writes ({', '.join(changed)}), "
            f"and the finished runs under {found} trained on those labels ({evaluated} has no "
            f"{LABELS_RECORD} to say so). To re-run them with today's labels, move {found} and "
            f"{found.parent.parent / 'runs' / found.name} away first; to finish them as they "
            f"began, write {record} with the settings they began with."
        )
    return None


def record_labels(base: PipelineConfig, evaluated: Path, settings: dict | None) -> None:
    """Write ``evaluated/labels.json`` (the label settings of the suite's runs) if absent."""
    record = evaluated / LABELS_RECORD
    if not record.is_file():
        chosen = wanted_label_settings(base, settings)
        atomic_write_json(record, {"settings": chosen})


def label_suite(
    base: PipelineConfig, data: Path, evaluated: Path, also: Sequence[Path] = ()
) -> None:
    """Label a suite's dataset with the settings its runs train on (:func:`suite_label_settings`)
    and record them in ``evaluated/labels.json``: every protocol's way to label a suite."""
    settings = suite_label_settings(base, data, evaluated, also)
    stage_label(base, data, settings)
    record_labels(base, evaluated, settings)


def train_config(cfg: PipelineConfig, data: Path, method: str, out: Path):
    """The TrainConfig of one run: the training preset, with the pipeline's dataset, method,
    lambda, length, seed and folder, then the unit's dotted settings (``cfg.train``)."""
    from arfm.config import get_path, replace_path
    from arfm.train.presets import get_preset

    base = get_preset(cfg.preset)
    objective = dataclasses.replace(
        base.objective,
        method=method,
        solver=dataclasses.replace(
            base.objective.solver, lam=cfg.lam, target_ess=cfg.target_ess, iters=cfg.iters
        ),
    )
    # A decaying schedule is fitted to the run's length; a flat one (the bench preset) is left as
    # it is, so that a run lengthened later resumes with the same configuration.
    optim = base.optim
    if optim.final_lr != optim.lr:
        optim = dataclasses.replace(optim, decay_steps=cfg.steps)
    config = dataclasses.replace(
        base,
        data=dataclasses.replace(base.data, dataset=str(data)),
        objective=objective,
        optim=optim,
        run=dataclasses.replace(base.run, steps=cfg.steps, seed=cfg.seed, out=str(out)),
    )
    for dotted, value in cfg.train:
        try:
            get_path(config, dotted)
        except AttributeError as err:
            raise ValueError(
                f"train setting {dotted!r}: no such TrainConfig field ({err})"
            ) from None
        config = replace_path(config, dotted, value)  # validated as arfm train validates it
    return config


def trained(run: Path, steps: int) -> bool:
    """Whether the run folder holds a checkpoint at ``steps`` or beyond (no file is read)."""
    from arfm.train.checkpoint import checkpoint_step, resolve_checkpoint

    try:
        return checkpoint_step(resolve_checkpoint(run)) >= steps
    except FileNotFoundError:
        return False


def stage_train(cfg: PipelineConfig, data: Path, method: str, out: Path) -> bool:
    """Train (or resume) the run in ``out`` to ``cfg.steps``; False where nothing was trained: a
    checkpoint at that length is there already, or another run under the bench's --out holds
    this very training and ``out`` is made from it (arfm.bench.twins). A run trained here gets
    the bench's record (its machine, data and labels: twins.RECORD)."""
    from arfm.bench import twins
    from arfm.train.checkpoint import checkpoint_step, resolve_checkpoint
    from arfm.train.loop import Trainer

    config = train_config(cfg, data, method, out)
    resume = False
    try:
        ckpt = resolve_checkpoint(out)
        if checkpoint_step(ckpt) >= cfg.steps:
            say(f"train {method}: reusing {ckpt}")
            return False
        resume = True
    except FileNotFoundError:
        twin = twins.find_twin(Path(cfg.out), config)
        if twin is not None:
            say(f"train {method}: {twin} is this training (the same configuration): linked")
            twins.link_twin(twin, out, config, Path(cfg.out))
            return False
    say(f"training {method} ({cfg.steps} steps{', resuming' if resume else ''}) in {out}")
    labels = twins.labels_digest(data)
    trainer = Trainer(config, resume=resume, progress=cfg.progress)
    (out / twins.TWIN_FILE).unlink(missing_ok=True)  # trained here from now on
    trainer.fit()
    twins.write_record(out, trainer.dataset_fingerprint, labels)
    return True


def evaluate_run(cfg: PipelineConfig, run: Path, paths: dict[float, Path]) -> dict[str, dict]:
    """Evaluate one training run at every sigma of ``paths`` whose result file is missing.

    The initial states are the runner's for seed 0 whatever the training seed, so every method
    and seed meets the same states (and the same action-noise streams). An evaluation of the
    same checkpoint with the same settings under the bench's --out is copied, not played again
    (arfm.bench.scored); every evaluation played here records what it scored.
    """
    from arfm.bench import scored
    from arfm.eval.learned import load_adapter
    from arfm.eval.runner import Runner

    config = runner_config(cfg, policy_image_size(run))
    found = {s: read_result(p) for s, p in paths.items() if p.is_file()}
    for sigma, result in found.items():
        check_evaluation(paths[sigma], result, config)
    todo = [s for s in paths if s not in found]
    if not todo:
        return {f"{s:g}": found[s] for s in paths}
    digest = scored.checkpoint_digest(run)
    scores = scored.Scores(cfg.out)
    for sigma in list(todo):
        at = dataclasses.replace(config, noise_std=sigma)
        if (source := scores.copy(paths[sigma], digest, cfg.seed, at)) is not None:
            say(
                f"eval {run} at noise {sigma:g}: {source} is this evaluation (the same "
                "checkpoint and settings): copied"
            )
            found[sigma] = read_result(paths[sigma])
            todo.remove(sigma)
    if todo:
        adapter, _ = load_adapter(run, seed=cfg.seed, n_action_steps=cfg.n_action_steps)
        with Runner(config) as runner:
            for sigma in todo:
                say(f"eval {run} at noise {sigma:g}")
                result = runner.run(adapter, noise_std=sigma)
                if (what := scored.record(digest, cfg.seed)) is not None:
                    result[scored.SCORED] = what
                paths[sigma].parent.mkdir(parents=True, exist_ok=True)
                atomic_write_json(paths[sigma], result)
                found[sigma] = read_result(paths[sigma])
    return {f"{s:g}": found[s] for s in paths}


EVAL_SETTINGS = ("suite", "episodes_per_task", "n_action_steps", "max_steps", "seed", "image_size")
"""The settings an existing evaluation JSON must share with the run that would reuse it."""


def check_evaluation(path: Path, result: dict, config) -> None:
    """Stop before a resumed run reuses an evaluation (``result``, read from ``path``) made with
    other settings (e.g. another n_action_steps), which would mix two protocols in one table."""
    recorded = result.get("config") or {}
    changed = [
        f"{k} {recorded[k]!r} there, {getattr(config, k)!r} now"
        for k in EVAL_SETTINGS
        if k in recorded and recorded[k] != getattr(config, k)
    ]
    if changed:
        raise ValueError(
            f"{path} was evaluated with other settings ({'; '.join(changed)}): use a new --out "
            "for these settings, or move that file away to evaluate again"
        )


def policy_image_size(run: Path) -> int | None:
    """The camera size the policy of ``run`` reads: a pixels-mode policy's, from its last
    checkpoint's configuration; None for a state-mode policy, or a run with no checkpoint yet."""
    from arfm.train.checkpoint import CONFIG_FILE, load_config, resolve_checkpoint

    try:
        policy = load_config(resolve_checkpoint(run) / CONFIG_FILE).policy
    except (FileNotFoundError, ValueError):  # no checkpoint yet, or no arfm configuration
        return None
    return policy.image_size if policy.obs_mode == "pixels" else None


def runner_config(cfg: PipelineConfig, image_size: int | None = None):
    """The evaluation settings: the runner's seed-0 states whatever the training seed, its
    cameras rendered at ``image_size`` (a pixels policy's, :func:`policy_image_size`; None: the
    runner's default, which a state policy does not look at)."""
    from arfm.envs.suites import resolve_tasks
    from arfm.eval.runner import RunnerConfig

    n_tasks = len(resolve_tasks(cfg.suite, cfg.tasks or None))
    sized = {} if image_size is None else {"image_size": image_size}
    config = RunnerConfig(
        **sized,
        suite=cfg.suite,
        tasks=cfg.tasks or None,
        episodes_per_task=cfg.eval_episodes_per_task,
        n_action_steps=cfg.n_action_steps,
        max_steps=cfg.eval_max_steps,
        n_envs=min(40, cfg.eval_episodes_per_task * n_tasks),
        workers=cfg.workers,
        seed=0,
    )
    for sigma in cfg.noise:
        dataclasses.replace(config, noise_std=sigma)  # every sigma validated
    return config


def stage_eval(cfg: PipelineConfig, method: str, run: Path, out: Path) -> dict[str, dict]:
    return evaluate_run(cfg, run, {s: out / method / f"noise{s:g}.json" for s in cfg.noise})


def read_log(run: Path) -> list[dict]:
    path = run / "train_log.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line]
