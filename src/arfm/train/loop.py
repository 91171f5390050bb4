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

What a run is built from and checked against before its first step is :mod:`arfm.train.build`;
where a resumed run goes on from, :mod:`arfm.train.resume`; what it reports per logged step
(train_log.jsonl, trackers, the weighting monitor, the progress bar), :mod:`arfm.train.steplog`.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from pathlib import Path

import torch

from arfm.core.flow import sample_time
from arfm.core.reduce import weighted_loss
from arfm.locks import LOCK_FILE
from arfm.objectives.base import objective_state
from arfm.threads import configure_threads
from arfm.train import build, tracking
from arfm.train import checkpoint as ckpt_io
from arfm.train.augment import augment, draw_factors
from arfm.train.config import TrainConfig
from arfm.train.errors import TrainingError
from arfm.train.optim import EMA, build_optimizer, learning_rate, set_learning_rate
from arfm.train.policy import build_policy, load_pretrained
from arfm.train.resume import (
    ResumePoint,
    cut_log,
    find_resume_point,
    refuse_existing_run,
    restore_state,
)
from arfm.train.sampling import SEED_STRIDE
from arfm.train.steplog import StepLogger

LOG_FILE = "train_log.jsonl"


def default_out(config: TrainConfig) -> Path:
    kind = f"{config.lerobot.kind}-" if config.lerobot.kind else ""
    return Path("runs") / f"{config.preset}-{kind}{config.objective.method}-seed{config.run.seed}"


def step_generator(seed: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed * SEED_STRIDE + step)


class Trainer:
    """One training run. ``fit()`` trains to ``config.run.steps`` and returns the output folder."""

    def __init__(self, config: TrainConfig, resume: bool = False, progress: bool = True):
        try:
            config = build.resolve_paths(config)
        except FileNotFoundError as err:
            raise TrainingError(f"cannot build the policy: {err}") from None
        self.out = Path(config.run.out) if config.run.out else default_out(config)
        build.check_out(self.out, config)
        self.progress = progress
        self.start_step = 0
        self.saved_step = 0
        self._lock = None
        made = build.missing_folders(self.out)  # the run's folder and the parents it will create
        try:
            self._setup(config, resume)
        except BaseException:
            self.close()
            self._remove_refused(made)
            raise

    def _remove_refused(self, made: list[Path]) -> None:
        """A run refused before it started leaves nothing behind (the lock made the folders)."""
        leftover = set(os.listdir(self.out)) if self.out.is_dir() else {"?"}
        if made and leftover <= {LOCK_FILE}:
            shutil.rmtree(self.out, ignore_errors=True)
            for folder in made[1:]:
                with contextlib.suppress(OSError):
                    folder.rmdir()  # only while empty

    # ------------------------------------------------------------------ set-up
    def _setup(self, config: TrainConfig, resume: bool) -> None:
        try:
            tracking.check(config.run.tensorboard, config.wandb)
        except tracking.MissingPackage as err:
            raise TrainingError(str(err)) from None
        point = self._resume_point(config, resume)  # the checkpoint's state, read once
        self.config = config
        started_with = point.threads if point is not None else None
        self.threads = configure_threads(config.run.threads or started_with)
        build.check_dataset(config)
        from arfm.data.labels import dataset_fingerprint

        self.dataset_fingerprint = dataset_fingerprint(config.data.dataset)
        self._setup_accelerator()  # first, so that each process builds its policy on its device
        if point is not None:
            point.check_processes(self.world, self.out)
        policy = self._build_policy(point)
        self._setup_labels(policy)
        self._setup_objective()
        self._setup_data(policy)
        self._setup_optimizer(policy)
        self.sampler = build.build_sampler(config, self.labels, self.store, self.world)
        self._prefetch, self._pending = None, {}
        if point is not None:
            self._restore(point)

    def _resume_point(self, config: TrainConfig, resume: bool) -> ResumePoint | None:
        """The checkpoint ``--resume`` continues; a fresh run must not overwrite one."""
        if resume:
            return find_resume_point(self.out, config)
        refuse_existing_run(self.out)
        return None

    def _setup_accelerator(self) -> None:
        self.accelerator = build.build_accelerator(self.config)
        self.rank = self.accelerator.process_index
        self.world = self.accelerator.num_processes
        if self.accelerator.is_main_process:  # before anything is written into the folder
            self._lock = build.acquire_lock(self.out)

    def _build_policy(self, point: ResumePoint | None) -> torch.nn.Module:
        """The policy, on this process's device: a resumed LeRobot policy from its checkpoint
        (the run's own weights, processors and normalisation statistics), else built from the
        configuration and, with ``--run.init_from``, given another run's weights."""
        config, device = self.config, self.accelerator.device
        torch.manual_seed(config.run.seed)
        try:
            if point is not None and config.lerobot.kind:
                return load_pretrained(point.checkpoint, device=device)
            policy = build_policy(config, work_dir=self.out, device=device)
            if config.run.init_from and point is None:
                build.init_weights(policy, config.run.init_from)
            return policy
        except (FileNotFoundError, ValueError) as err:
            raise TrainingError(f"cannot build the policy: {err}") from err

    def _setup_labels(self, policy: torch.nn.Module) -> None:
        """The label table, with the columns the objective and the policy read."""
        self.pc = policy.config
        self.label_columns = tuple(getattr(policy, "label_columns", ()))
        self.sample_draws = tuple(getattr(policy, "sample_draws", ()))
        self.labels = build.check_inputs(self.config, self.label_columns)

    def _setup_objective(self) -> None:
        self.objective = self.config.objective.build()
        self.objective_state = objective_state(self.objective)  # lam auto's running statistics
        if self.objective_state is not None:
            self.objective_state.to(self.accelerator.device)

    def _setup_data(self, policy: torch.nn.Module) -> None:
        """The frame store, and the policy fitted to it: pi0_mini's normaliser (LeRobot's
        processors bring their own) and recap's per-task thresholds of its label columns."""
        main = self.accelerator.is_main_process
        self.store = build.open_store(self.config, self.pc, self.progress and main)
        if hasattr(policy, "normalizer"):
            build.check_policy_fits_data(self.config.policy, self.store)
            stats = self.store.stats()
            stats.update(build.label_stats(self.labels, self.store.index, self.label_columns))
            policy.normalizer.set_stats(stats)
        if hasattr(policy, "fit_labels"):
            columns = {c: self.labels.lookup(self.store.index, c) for c in self.label_columns}
            policy.fit_labels(columns, self.store.task_index)

    def _setup_optimizer(self, policy: torch.nn.Module) -> None:
        config = self.config
        self.ema = EMA(policy, config.optim.ema_decay) if config.optim.ema_decay else None
        optimizer = build_optimizer(policy.parameters(), config.optim)
        self.policy, self.optimizer = self.accelerator.prepare(policy, optimizer)

    def _restore(self, point: ResumePoint) -> None:
        """The checkpoint's state, and the training log cut back to its step."""
        model = self.accelerator.unwrap_model(self.policy)
        restore_state(point, model, self.optimizer, self.ema, self.objective_state)
        self.start_step = self.saved_step = point.step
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
        for key in self.sample_draws:  # the policy's own random numbers (protocol.py)
            batch[key] = torch.rand(total, generator=g)[mine]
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
        self._write_config()
        try:
            with self._step_logger() as logger:
                self.policy.train()
                for step in range(self.start_step, self.config.run.steps):
                    metrics = self.train_step(step)
                    done = step + 1
                    if logger.due(done):
                        row = logger.row(step, metrics, self.per_process_keys)
                        self._check_loss(row)
                        logger.write(row)
                    logger.advance()
                    if self._save_due(done):
                        self.save(done)
        finally:
            self._stop_prefetch()
            self.close()
        return self.out

    def _write_config(self) -> None:
        """train_config.json, the record of the run (the main process's)."""
        if self.accelerator.is_main_process:
            self.out.mkdir(parents=True, exist_ok=True)
            ckpt_io.save_config(self.out / ckpt_io.CONFIG_FILE, self.config)

    def _step_logger(self) -> StepLogger:
        return StepLogger(
            self.config,
            self.out,
            self.out / LOG_FILE,
            self.start_step,
            self.accelerator,
            self.sampler,
            self.progress,
        )

    def _save_due(self, done: int) -> bool:
        run = self.config.run
        return done % run.save_every == 0 or done == run.steps

    def _kept(self, written: str) -> str:
        """What the run leaves when it stops: the last checkpoint it wrote (``written`` says
        what it holds), or none."""
        if self.saved_step:
            return f"the checkpoint of step {self.saved_step} {written}"
        return "no checkpoint was written"

    def _check_loss(self, row: dict[str, float]) -> None:
        """The run stops (on every process: the loss is averaged over them) at a loss that is
        NaN or inf."""
        if not math.isfinite(row["train/loss"]):
            raise TrainingError(
                f"the loss is {row['train/loss']} at step {row['step']}: lower --optim.lr or "
                f"check the dataset and its labels; {self._kept('is intact')}"
            )

    def _stop_prefetch(self) -> None:
        if self._prefetch is not None:
            self._prefetch.shutdown(cancel_futures=True)
            self._prefetch, self._pending = None, {}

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
            raise TrainingError(
                f"the weights hold NaN or inf at step {step}, so no checkpoint was written: lower "
                f"--optim.lr or check the dataset and its labels; {self._kept('(finite) is kept')}"
            )
        if not self.accelerator.is_main_process:
            return None
        objective = self.objective_state.state_dict() if self.objective_state is not None else None
        path = ckpt_io.save_checkpoint(
            self.out, step, model, self.config, self.optimizer, ema, objective,
            dataset_fingerprint=self.dataset_fingerprint, threads=self.threads,
            processes=self.world,
        )  # fmt: skip
        self.saved_step = step
        return path
