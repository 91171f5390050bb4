"""The training loop shared by every objective: per-sample losses -> weights -> one scalar.

    per_sample = policy(batch, noise, time)                       # [B], docs/algorithm.md
    w, stats   = objective.weights(per_sample.detach(), R*)       # [B], global-batch statistics
    loss       = weighted_loss(per_sample, w)                     # sum_i w_i L_i
               + extras["aux_loss"]                               # when the policy returns one

A policy may return ``(per_sample, extras)`` instead of ``per_sample`` (reinbot: its weighted
return regression and diagnostics) and may ask for label columns in its batches
(:mod:`arfm.policies.protocol`). Which policy a run trains is :func:`arfm.train.policy.build_policy`.

Everything random in a step — which frames, the noise, the flow times, the augmentation — is
drawn from a generator seeded by (seed, step) for the global batch, and the batch order walks seeded
per-epoch permutations. A run therefore needs no data-loader state to resume: the optimiser
state and the step count make the rest of the run bit-identical to an uninterrupted one (CPU).

Multi-GPU: ``accelerate launch --multi_gpu --num_processes N -m arfm train ...``; each process
draws its own slice of the global batch, and the ARFM statistics are global (arfm.core).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from arfm import config as cfg_io
from arfm.core.flow import sample_time
from arfm.core.reduce import weighted_loss
from arfm.data.chunks import FrameStore, Selection
from arfm.io import open_text_nofollow
from arfm.locks import LOCK_FILE, OutputBusyError, OutputLock
from arfm.objectives.base import objective_state
from arfm.threads import configure_threads
from arfm.train import checkpoint as ckpt_io
from arfm.train import diagnostics, tracking
from arfm.train.augment import augment, draw_factors
from arfm.train.config import TrainConfig
from arfm.train.optim import EMA, build_optimizer, learning_rate, set_learning_rate
from arfm.train.policy import build_policy, load_pretrained
from arfm.train.sampling import SEED_STRIDE, AdvantageSampler, EpochSampler

LOG_FILE = "train_log.jsonl"


class TrainingError(RuntimeError):
    """The run cannot start or go on; the message says why and what to do."""


def default_out(config: TrainConfig) -> Path:
    kind = f"{config.lerobot.kind}-" if config.lerobot.kind else ""
    return Path("runs") / f"{config.preset}-{kind}{config.objective.method}-seed{config.run.seed}"


def policy_keys(p) -> list[str]:
    """The dataset columns a policy reads, from its config (pi0_mini's or a LeRobot policy's)."""
    keys = [p.state_key]
    keys += list(p.cameras) if p.obs_mode == "pixels" else [p.env_state_key]
    return keys


def step_generator(seed: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed * SEED_STRIDE + step)


def _absolute(path: str) -> str:
    return os.path.abspath(os.path.expanduser(path)) if path else path


def resolve_paths(config: TrainConfig) -> TrainConfig:
    """The configuration with the paths it reads absolute, and ``--policy.path`` resolved to the
    pretrained folder it names (a hub id to its cached snapshot, a run to its newest checkpoint):
    what train_config.json records, so the record says what was read from wherever it is read."""
    lerobot = config.lerobot
    if lerobot.path:
        from arfm.policies.lerobot.factory import pretrained_folder

        lerobot = dataclasses.replace(lerobot, path=str(pretrained_folder(lerobot.path)))
    if lerobot.tokenizer and Path(lerobot.tokenizer).expanduser().is_dir():  # else a hub id
        lerobot = dataclasses.replace(lerobot, tokenizer=_absolute(lerobot.tokenizer))
    return dataclasses.replace(
        config,
        lerobot=lerobot,
        data=dataclasses.replace(config.data, dataset=_absolute(config.data.dataset)),
        run=dataclasses.replace(
            config.run, out=_absolute(config.run.out), init_from=_absolute(config.run.init_from)
        ),
    )


def check_dataset(config: TrainConfig) -> Path:
    root = Path(config.data.dataset)
    if not config.data.dataset:
        raise TrainingError(
            "no dataset: pass --dataset.root DIR (a LeRobotDataset v3.0 root; --dataset DIR for "
            "short), or --dataset.repo_id ID of one downloaded before"
        )
    if not (root / "meta" / "info.json").is_file():
        raise TrainingError(f"{root} is not a LeRobotDataset root (no meta/info.json)")
    from arfm.data.episodes import DatasetError, open_dataset

    try:
        open_dataset(root)  # a broken dataset is reported as such, not as a label problem
    except (DatasetError, FileNotFoundError) as err:
        raise TrainingError(f"the dataset cannot be used: {err}") from None
    return root


def check_inputs(config: TrainConfig, label_columns: tuple[str, ...] = ()):
    """Everything that can be checked before the first step; returns the label table, or None
    when neither the objective (advantages) nor the policy (``label_columns``) needs labels."""
    root = check_dataset(config)
    objective = config.objective.build()
    needs_advantages = objective.needs_advantages or config.data.sampling == "advantage"
    columns = (("advantage",) if needs_advantages else ()) + tuple(label_columns)
    if not columns:
        return None
    who = f"--method {objective.name}"
    if config.data.sampling == "advantage" and not objective.needs_advantages:
        who = "--data.sampling advantage"
    from arfm.data.labels import LABELS_FILE, LabelTable

    if not (root / LABELS_FILE).is_file():
        raise TrainingError(
            f"{who} needs labels ({', '.join(columns)}), but {root} has none "
            f"({LABELS_FILE}): run `arfm label --dataset {root}` first"
        )
    try:
        labels = LabelTable.load(root)
    except ValueError as err:  # stale or invalid labels; the message says what to do
        raise TrainingError(f"the labels do not match the dataset: {err}") from None
    missing = [c for c in columns if c not in labels.columns]
    if missing:
        raise TrainingError(
            f"{who} needs the label columns {', '.join(missing)}, which the "
            f"labels in {root} lack: re-run `arfm label --dataset {root}`"
        )
    return labels


def label_stats(labels, index: torch.Tensor, columns: tuple[str, ...]) -> dict:
    """Mean and std of label ``columns`` over the frames ``index`` (the training selection), in
    the layout of :meth:`FrameStore.stats`."""
    out = {}
    for column in columns:
        v = labels.lookup(index, column).double()
        out[column] = {"mean": [v.mean().item()], "std": [v.std(unbiased=False).item()]}
    return out


def cut_log(log: Path, step: int) -> None:
    """Rewrite the training log ``log`` to its rows up to ``step`` (a resumed run goes on from
    there). A last line that is not JSON is what a run killed while writing it leaves: it is
    dropped, with a note; a broken line before the last one is an error naming the file."""
    lines = log.read_text().splitlines()
    kept = []
    for number, line in enumerate(lines, 1):
        if not line:
            continue
        try:
            row = json.loads(line)
            at = int(row["step"])
        except (ValueError, KeyError, TypeError) as err:
            if number == len(lines):
                print(f"arfm train: note: dropped the torn last line of {log}", file=sys.stderr)
                break
            raise TrainingError(
                f"--resume: {log} line {number} is not a training log row ({err}): move the file "
                "away to resume without it"
            ) from None
        if at <= step:
            kept.append(line)
    ckpt_io.atomic_write_text(log, "".join(k + "\n" for k in kept))


def _missing_folders(path: Path) -> list[Path]:
    """``path`` and those of its parents that do not exist yet, innermost first."""
    missing = []
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    return missing


class Trainer:
    """One training run. ``fit()`` trains to ``config.run.steps`` and returns the output folder."""

    def __init__(self, config: TrainConfig, resume: bool = False, progress: bool = True):
        try:
            config = resolve_paths(config)
        except FileNotFoundError as err:
            raise TrainingError(f"cannot build the policy: {err}") from None
        self.out = Path(config.run.out) if config.run.out else default_out(config)
        if self.out.exists() and not self.out.is_dir():
            raise TrainingError(f"--out {self.out} is a file: give a folder for the run")
        if config.data.dataset:
            data, out = Path(config.data.dataset).resolve(), self.out.resolve()
            if out == data or data in out.parents:
                raise TrainingError(
                    f"--out {self.out} is inside the dataset {data}: the run's files would change "
                    "the dataset's folder; choose an output folder outside it"
                )
        self.progress = progress
        self.start_step = 0
        self._lock = None
        made = _missing_folders(self.out)  # the run's folder and the parents it will create
        try:
            self._setup(config, resume)
        except BaseException:
            self.close()
            # A run refused before it started leaves nothing behind (the lock made the folders).
            leftover = set(os.listdir(self.out)) if self.out.is_dir() else {"?"}
            if made and leftover <= {LOCK_FILE}:
                shutil.rmtree(self.out, ignore_errors=True)
                for folder in made[1:]:
                    with contextlib.suppress(OSError):
                        folder.rmdir()  # only while empty
            raise

    def _setup(self, config: TrainConfig, resume: bool) -> None:
        from accelerate import Accelerator

        try:
            tracking.check(config.run.tensorboard, config.wandb)
        except tracking.MissingPackage as err:
            raise TrainingError(str(err)) from None
        resume_ckpt, resume_state = None, {}
        if resume:  # the checkpoint's training state is read once, here
            resume_ckpt, resume_state, config = self._resume_config(config)
        elif ckpt_io.has_last(self.out / ckpt_io.CHECKPOINTS):
            raise TrainingError(
                f"{self.out} already holds a run: pass --resume to continue it, or choose "
                "another --out"
            )
        self.config = config
        self.threads = configure_threads(config.run.threads or resume_state.get("threads"))
        check_dataset(config)
        from arfm.data.labels import dataset_fingerprint

        self.dataset_fingerprint = dataset_fingerprint(config.data.dataset)
        self.saved_step = 0
        # First, so that each process builds its policy on its own device.
        mp = config.run.mixed_precision
        if mp == "auto":
            mp = "bf16" if torch.cuda.is_available() else "no"
        handlers = []
        if config.lerobot.kind:  # LeRobot's models hold parameters a step never uses (lm heads)
            from accelerate.utils import DistributedDataParallelKwargs

            handlers.append(DistributedDataParallelKwargs(find_unused_parameters=True))
        self.accelerator = Accelerator(
            mixed_precision=mp, cpu=not torch.cuda.is_available(), kwargs_handlers=handlers
        )
        self.rank = self.accelerator.process_index
        self.world = self.accelerator.num_processes
        if self.accelerator.is_main_process:  # before anything is written into the folder
            try:
                self._lock = OutputLock(self.out, "arfm train").acquire()
            except OutputBusyError as err:
                raise TrainingError(str(err)) from None
            except OSError as err:
                raise TrainingError(f"cannot write into --out {self.out}: {err}") from None
        device = self.accelerator.device
        torch.manual_seed(config.run.seed)
        try:
            if resume_ckpt is not None and config.lerobot.kind:
                # The run's own weights, processors and normalisation statistics.
                policy = load_pretrained(resume_ckpt, device=device)
            else:
                policy = build_policy(config, work_dir=self.out, device=device)
                if config.run.init_from and resume_ckpt is None:
                    self._init_weights(policy, config.run.init_from)
        except (FileNotFoundError, ValueError) as err:
            raise TrainingError(f"cannot build the policy: {err}") from err
        self.pc = policy.config
        self.label_columns = tuple(getattr(policy, "label_columns", ()))
        self.labels = check_inputs(config, self.label_columns)
        self.objective = config.objective.build()
        self.objective_state = objective_state(self.objective)  # lam auto's running statistics
        if self.objective_state is not None:
            self.objective_state.to(device)

        self.store = FrameStore(
            config.data.dataset,
            policy_keys(self.pc),
            self.pc.horizon,
            Selection(config.data.tasks, config.data.episodes_per_task, config.profiles),
            progress=self.progress and self.accelerator.is_main_process,
            camera_memory_gb=config.data.camera_memory_gb,
        )
        if hasattr(policy, "normalizer"):  # pi0_mini; LeRobot's processors bring their own
            self._check_policy_fits_data()
            stats = self.store.stats()
            stats.update(label_stats(self.labels, self.store.index, self.label_columns))
            policy.normalizer.set_stats(stats)
        if hasattr(policy, "fit_labels"):  # recap: per-task thresholds of its label columns
            columns = {c: self.labels.lookup(self.store.index, c) for c in self.label_columns}
            policy.fit_labels(columns, self.store.task_index)
        self.ema = EMA(policy, config.optim.ema_decay) if config.optim.ema_decay else None
        optimizer = build_optimizer(policy.parameters(), config.optim)
        self.policy, self.optimizer = self.accelerator.prepare(policy, optimizer)
        if config.data.sampling == "advantage":
            self.sampler = AdvantageSampler(
                self.labels.advantages(self.store.index).double(),
                self.store.task_index,
                self.store.episode_index,
                config.data,
                self.world,
                config.run.seed,
            )
        else:
            self.sampler = EpochSampler(
                len(self.store), config.data.batch_size, self.world, config.run.seed
            )
        self._prefetch, self._pending = None, {}
        if resume_ckpt is not None:
            self._load_state(resume_ckpt, resume_state)

    # ------------------------------------------------------------------ set-up helpers
    def _resume_config(self, config: TrainConfig):
        saved_path = self.out / ckpt_io.CONFIG_FILE
        try:
            ckpt = ckpt_io.resolve_checkpoint(self.out)
        except (FileNotFoundError, ValueError) as err:
            raise TrainingError(f"--resume: {err}") from err
        if ckpt_io.is_old_layout(ckpt):
            raise TrainingError(
                f"--resume: {self.out} holds checkpoints of arfm's earlier layout ({ckpt.name}), "
                f"which --resume does not continue (checkpoints are now {ckpt_io.CHECKPOINTS}/"
                f"NNNNNN/{{{ckpt_io.PRETRAINED},{ckpt_io.STATE_DIR}}}, LeRobot's layout): train "
                f"the run again in a new --out; its checkpoints still load for `arfm eval "
                f"--checkpoint {self.out}` and --run.init_from"
            )
        if not saved_path.is_file():
            raise TrainingError(
                f"--resume: {self.out} has no {ckpt_io.CONFIG_FILE}: it is not a run folder of "
                "arfm train"
            )
        saved = ckpt_io.load_config(saved_path)
        state = ckpt_io.load_training_state(ckpt)
        at = ckpt_io.checkpoint_step(ckpt)
        if config.run.steps < at:
            raise TrainingError(
                f"--resume: the run in {self.out} is at step {at} already; --steps "
                f"{config.run.steps} is below it (pass --steps {at} or more to go on)"
            )
        # Only the length of the run (and where its metrics go besides train_log.jsonl) may
        # change on resume; anything else would not be "exact". The folder may have moved
        # (run.out), and the dataset too if it holds the same data.
        run = dataclasses.replace(
            config.run, steps=saved.run.steps, out=saved.run.out, threads=saved.run.threads,
            tensorboard=saved.run.tensorboard,
        )  # fmt: skip
        mine = dataclasses.replace(config, run=run, wandb=saved.wandb)
        if self._same_dataset(mine.data.dataset, saved.data.dataset, state):
            mine = dataclasses.replace(
                mine, data=dataclasses.replace(mine.data, dataset=saved.data.dataset)
            )
        if mine != saved:
            was, now = cfg_io.flatten(saved), cfg_io.flatten(mine)
            diffs = [
                f"--{k} ({was[k]!r} in the run, {now[k]!r} now)" for k in was if was[k] != now[k]
            ]
            raise TrainingError(
                f"--resume: {'; '.join(diffs)} differ from the run in {self.out}; only --steps "
                f"may change (its configuration is in {saved_path})"
            )
        return ckpt, state, config

    @staticmethod
    def _init_weights(policy, source: str) -> None:
        """--run.init_from: the weights of another pi0_mini run of the same architecture."""
        if not hasattr(policy, "load_weights"):
            raise ValueError(
                "--run.init_from starts pi0_mini from another run; a LeRobot policy starts from "
                "a pretrained folder with --policy.path"
            )
        ckpt = ckpt_io.resolve_checkpoint(Path(source))
        saved = json.loads((ckpt / "config.json").read_text())
        if saved != policy.pretrained_config():
            raise ValueError(
                f"--run.init_from {source} holds a {saved.get('policy')} policy whose "
                "configuration differs from this run's: fine-tune with the same preset and method"
            )
        policy.load_weights(ckpt)  # the weights that run is evaluated with (its EMA's, if kept)
        if (ckpt / ckpt_io.OLD_EMA).is_file():  # the earlier layout kept the EMA beside them
            from arfm.policies.weights import load_into

            load_into(policy, ckpt / ckpt_io.OLD_EMA)
        # The normaliser is set from this run's data afterwards.

    @staticmethod
    def _same_dataset(mine: str, saved: str, state: dict) -> bool:
        """The same data: the content fingerprint the run recorded, wherever the folder is now
        (a moved copy resumes); a run without one is compared by its folder. A dataset changed in
        place since the run began (re-collected, relabelled data files) is refused."""
        same_folder = Path(mine).resolve() == Path(saved).resolve()
        recorded = state.get("dataset_fingerprint")
        if recorded is None or not (Path(mine) / "meta" / "info.json").is_file():
            return same_folder
        from arfm.data.labels import dataset_fingerprint

        if dataset_fingerprint(mine) == recorded:
            return True
        if same_folder:
            raise TrainingError(
                f"--resume: the dataset at {mine} changed since the run began (its content "
                "fingerprint differs from the one the checkpoint recorded): resume on the data "
                "the run trained on, or start a new run in another --out"
            )
        return False

    def _check_policy_fits_data(self) -> None:
        p, data = self.config.policy, self.store.data
        dims = {"action": p.action_dim, p.state_key: p.state_dim}
        if p.obs_mode == "state":
            dims[p.env_state_key] = p.env_state_dim
        for key, dim in dims.items():
            if data[key].shape[1] != dim:
                raise TrainingError(
                    f"the dataset's {key} has {data[key].shape[1]} dims, the policy expects {dim}: "
                    f"set --policy.{'action_dim' if key == 'action' else 'state_dim' if key == p.state_key else 'env_state_dim'}"
                )
        for cam in self.store.camera_keys:
            size = self.store.image_sizes[cam]
            if size != p.image_size:
                raise TrainingError(f"{cam} images are {size} px, set --policy.image_size {size}")

    def _load_state(self, ckpt: Path, state: dict) -> None:
        model = self.accelerator.unwrap_model(self.policy)
        model.load_weights(ckpt)  # the pretrained folder's: the EMA when the run keeps one
        if self.ema is not None:
            self.ema.load_state_dict(model.state_dict())
            ckpt_io.load_training_weights(model, ckpt)
        self.optimizer.load_state_dict(state["optimizer"])
        if self.objective_state is not None:
            self.objective_state.load_state_dict(state["objective"])
        ckpt_io.restore_rng(state["rng"])
        self.start_step = int(state["step"])
        log = self.out / LOG_FILE
        if log.exists() and self.accelerator.is_main_process:
            cut_log(log, self.start_step)

    # ------------------------------------------------------------------ one step
    def make_batch(self, step: int) -> tuple[dict, torch.Tensor, torch.Tensor]:
        """This process's slice of step ``step``'s global batch, with its noise and flow times.

        The random draws are made for the whole global batch from one generator per step and
        sliced by rank, so N processes train on exactly the samples, noise and times that one
        process with an N times larger batch would.
        """
        cfg = self.config
        b = cfg.data.batch_size
        g = step_generator(cfg.run.seed, step)
        mine = slice(self.rank * b, (self.rank + 1) * b)
        total = b * self.world
        noise = torch.randn(total, *self.pc.noise_shape, generator=g)[mine]
        t = sample_time(total, distribution=self.pc.time_distribution, generator=g)[mine]
        batch = self._frames(step)
        device = self.accelerator.device
        if self.pc.obs_mode == "pixels":
            factors = None
            if cfg.data.augment:
                factors = {k: v[mine] for k, v in draw_factors(total, g).items()}
            for cam in self.store.camera_keys:
                img = batch[cam].to(device).float() / 255.0
                batch[cam] = augment(img, factors) if factors is not None else img
        for k, v in batch.items():
            if isinstance(v, torch.Tensor):
                batch[k] = v.to(device)
        return batch, noise.to(device), t.to(device)

    def _frames(self, step: int) -> dict:
        """The store's batch for ``step``. When camera frames are decoded batch by batch, the next
        step's batch is decoded in a background thread meanwhile (its rows are known already)."""
        if self.store.cameras_in_memory:
            return self.store.batch(self.sampler.rows(step, self.rank))
        if self._prefetch is None:
            from concurrent.futures import ThreadPoolExecutor

            self._prefetch = ThreadPoolExecutor(1, thread_name_prefix="arfm-frames")
        pending = self._pending.pop(step, None)
        batch = (
            pending.result() if pending else self.store.batch(self.sampler.rows(step, self.rank))
        )
        if step + 1 < self.config.run.steps:
            rows = self.sampler.rows(step + 1, self.rank)
            self._pending[step + 1] = self._prefetch.submit(self.store.batch, rows)
        return batch

    def train_step(self, step: int) -> dict[str, torch.Tensor]:
        cfg = self.config
        batch, noise, t = self.make_batch(step)
        advantages = None
        if self.objective.needs_advantages:
            advantages = self.labels.advantages(batch["index"])
        for column in self.label_columns:
            batch[column] = self.labels.lookup(batch["index"], column)
        set_learning_rate(self.optimizer, learning_rate(step, cfg.optim))
        with self.accelerator.autocast():
            per_sample, extras = self.policy(batch, noise=noise, time=t)  # a FlowLoss
        weights, stats = self.objective.weights(per_sample.detach(), advantages)
        loss = weighted_loss(per_sample, weights)
        if "aux_loss" in extras:
            loss = loss + extras["aux_loss"]
        self.optimizer.zero_grad(set_to_none=True)
        self.accelerator.backward(loss)
        if cfg.optim.grad_clip > 0:
            grad_norm = self.accelerator.clip_grad_norm_(
                self.policy.parameters(), cfg.optim.grad_clip
            )
        else:
            grad_norm = torch.linalg.vector_norm(
                torch.stack([p.grad.norm() for p in self.policy.parameters() if p.grad is not None])
            )
        self.optimizer.step()
        if self.ema is not None:
            self.ema.update(self.accelerator.unwrap_model(self.policy), step + 1)
        out = {
            "train/loss": loss.detach(),
            "train/loss_mean": per_sample.detach().float().mean(),
            "train/grad_norm": torch.as_tensor(grad_norm).detach(),
        }
        out.update({f"train/{k}": v for k, v in stats.items()})
        diagnostics = {f"train/{k}": v.detach() for k, v in extras.items()}
        self.per_process_keys = ("train/loss", "train/loss_mean", *diagnostics)
        out.update(diagnostics)
        return out

    # ------------------------------------------------------------------ the run
    def fit(self) -> Path:
        cfg = self.config
        main = self.accelerator.is_main_process
        if main:
            self.out.mkdir(parents=True, exist_ok=True)
            ckpt_io.save_config(self.out / ckpt_io.CONFIG_FILE, cfg)
        trackers = []
        try:
            if main:
                record = cfg_io.to_dict(cfg)
                resumed = self.start_step > 0
                trackers = tracking.open_trackers(
                    cfg.run.tensorboard, cfg.wandb, self.out, record, resumed
                )
        except Exception as err:
            self.close()
            raise TrainingError(f"cannot start the experiment tracker: {err}") from err
        # A fresh run starts a clean log (an earlier run killed before its first checkpoint
        # leaves one); a resumed run appends to the log cut back to its checkpoint.
        # Opened without following a link: one planted there would be overwritten.
        log = open_text_nofollow(self.out / LOG_FILE, append=self.start_step > 0) if main else None
        # Warns while ARFM's weighting is off (alpha* at a clip bound, ESS/B too low); a resumed
        # run's monitor first replays the log it continues.
        monitor = (
            diagnostics.RunMonitor.open(cfg, self.out, self.out / LOG_FILE, self.start_step > 0)
            if main
            else None
        )
        self.saved_step = self.start_step
        bar = tqdm(
            total=cfg.run.steps,
            initial=self.start_step,
            desc=f"train {cfg.objective.method}",
            disable=not (self.progress and main),
            dynamic_ncols=True,
        )
        self.policy.train()
        tick = time.perf_counter()
        try:
            for step in range(self.start_step, cfg.run.steps):
                metrics = self.train_step(step)
                done = step + 1
                if done % cfg.run.log_every == 0 or done == cfg.run.steps:
                    now = time.perf_counter()
                    # Losses and the policy's diagnostics are per process; everything else is
                    # global already (arfm.core).
                    for key in self.per_process_keys:
                        metrics[key] = self.accelerator.reduce(metrics[key], reduction="mean")
                    row = {"step": done, "train/lr": learning_rate(step, cfg.optim)}
                    row.update({k: float(v) for k, v in metrics.items()})
                    if isinstance(self.sampler, AdvantageSampler):
                        # the share of the frames advantage sampling effectively draws from
                        row["train/sampled_frac"] = self.sampler.effective_fraction
                        row["train/sampling_temperature"] = self.sampler.temperature
                    if not math.isfinite(row["train/loss"]):
                        kept = (
                            f"the checkpoint of step {self.saved_step} is intact"
                            if self.saved_step
                            else "no checkpoint was written"
                        )
                        raise TrainingError(
                            f"the loss is {row['train/loss']} at step {done}: lower --optim.lr or "
                            f"check the dataset and its labels; {kept}"
                        )
                    elapsed = (now - tick) / cfg.run.log_every
                    row["time/step_s"] = elapsed
                    row["train/samples_per_s"] = (
                        cfg.data.batch_size * self.world / max(elapsed, 1e-9)
                    )
                    tick = now
                    if log is not None:
                        log.write(json.dumps(row) + "\n")
                        log.flush()
                    for tracker in trackers:
                        tracker.log(row, done)
                    if monitor is not None:
                        monitor.log(row)
                    postfix = {"loss": f"{row['train/loss']:.4f}"}
                    if "train/alpha" in row:
                        postfix["alpha"] = f"{row['train/alpha']:.3g}"
                        postfix["ess"] = f"{row['train/ess_frac']:.2f}"
                    if "train/cond_rms" in row:
                        postfix["cond"] = f"{row['train/cond_rms']:.3g}"
                    bar.set_postfix(postfix)
                bar.update(1)
                if done % cfg.run.save_every == 0 or done == cfg.run.steps:
                    self.save(done)
        finally:
            bar.close()
            if monitor is not None:
                monitor.close()
            if log is not None:
                log.close()
            for tracker in trackers:
                tracker.close()
            if self._prefetch is not None:
                self._prefetch.shutdown(cancel_futures=True)
                self._prefetch, self._pending = None, {}
            self.close()
        return self.out

    def close(self) -> None:
        """Release the run folder's lock (``fit`` does it when it ends)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def save(self, step: int) -> Path | None:
        """Write the checkpoint of ``step``, unless its weights hold NaN or inf: then the run
        stops (on every process) and the last checkpoint written, which was finite, stays."""
        self.accelerator.wait_for_everyone()
        model = self.accelerator.unwrap_model(self.policy)
        ema = self.ema.state_dict() if self.ema is not None else None
        tensors = [*model.state_dict().values(), *(ema.values() if ema else ())]
        if not all(bool(torch.isfinite(t).all()) for t in tensors if t.is_floating_point()):
            kept = (
                f"the checkpoint of step {self.saved_step} (finite) is kept"
                if self.saved_step
                else "no checkpoint was written"
            )
            raise TrainingError(
                f"the weights hold NaN or inf at step {step}, so no checkpoint was written: lower "
                f"--optim.lr or check the dataset and its labels; {kept}"
            )
        if not self.accelerator.is_main_process:
            return None
        objective = self.objective_state.state_dict() if self.objective_state is not None else None
        path = ckpt_io.save_checkpoint(
            self.out, step, model, self.config, self.optimizer, ema, objective,
            dataset_fingerprint=self.dataset_fingerprint, threads=self.threads,
        )  # fmt: skip
        self.saved_step = step
        return path
