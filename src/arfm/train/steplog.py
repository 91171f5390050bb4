"""What a run reports as it trains: one row of metrics per logged step, written to the training
log (``train_log.jsonl``, JSON lines), the experiment trackers and the weighting monitor, and the
progress bar with the loss (and alpha*, ESS/B, the conditioning's RMS when there are such).

Only the main process writes; every process builds the row, since the losses and the policy's
diagnostics are averaged over the processes (a collective call), while everything else is global
already (arfm.core). :class:`StepLogger` opens all of it as one context manager and closes it in
the reverse order, also when the run stops with an error.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import torch
from tqdm.auto import tqdm

from arfm import config as cfg_io
from arfm.io import open_text_nofollow
from arfm.train import diagnostics, tracking
from arfm.train.config import TrainConfig
from arfm.train.errors import TrainingError
from arfm.train.optim import learning_rate
from arfm.train.sampling import AdvantageSampler, EpochSampler

if TYPE_CHECKING:
    from accelerate import Accelerator


class StepLogger:
    """The log rows of one run of ``config`` in ``out`` from ``start_step`` on."""

    def __init__(
        self,
        config: TrainConfig,
        out: Path,
        log: Path,
        start_step: int,
        accelerator: Accelerator,
        sampler: AdvantageSampler | EpochSampler,
        progress: bool,
    ):
        self.config = config
        self.out = out
        self.log_path = log
        self.start_step = start_step
        self.accelerator = accelerator
        self.sampler = sampler
        self.progress = progress
        self.main = accelerator.is_main_process
        self._stack: contextlib.ExitStack | None = None
        self._trackers: list = []
        self._log: TextIO | None = None
        self._monitor: diagnostics.RunMonitor | None = None
        self._bar = None
        self._tick = 0.0

    @property
    def resumed(self) -> bool:
        return self.start_step > 0

    # ------------------------------------------------------------------ open and close
    def __enter__(self) -> StepLogger:
        with contextlib.ExitStack() as stack:
            if self.main:
                self._trackers = self._open_trackers()
                stack.callback(self._close_trackers)
                self._log = stack.enter_context(self._open_log())
                self._monitor = self._open_monitor()
                if self._monitor is not None:
                    stack.callback(self._monitor.close)
            self._bar = stack.enter_context(self._open_bar())
            self._stack = stack.pop_all()
        self._tick = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        if self._stack is not None:
            self._stack.close()
            self._stack = None

    def _open_trackers(self) -> list:
        cfg = self.config
        try:
            return tracking.open_trackers(
                cfg.run.tensorboard, cfg.wandb, self.out, cfg_io.to_dict(cfg), self.resumed
            )
        except Exception as err:
            raise TrainingError(f"cannot start the experiment tracker: {err}") from err

    def _close_trackers(self) -> None:
        for tracker in self._trackers:
            tracker.close()

    def _open_log(self) -> TextIO:
        """A fresh run starts a clean log (an earlier run killed before its first checkpoint
        leaves one); a resumed run appends to the log cut back to its checkpoint. Opened without
        following a link: one planted there would be overwritten."""
        return open_text_nofollow(self.log_path, append=self.resumed)

    def _open_monitor(self) -> diagnostics.RunMonitor | None:
        """Warns while ARFM's weighting is off (alpha* at a clip bound, ESS/B too low); a resumed
        run's monitor first replays the log it continues."""
        return diagnostics.RunMonitor.open(self.config, self.out, self.log_path, self.resumed)

    def _open_bar(self) -> tqdm:
        cfg = self.config
        return tqdm(
            total=cfg.run.steps,
            initial=self.start_step,
            desc=f"train {cfg.objective.method}",
            disable=not (self.progress and self.main),
            dynamic_ncols=True,
        )

    # ------------------------------------------------------------------ one row
    def due(self, done: int) -> bool:
        """Whether the step that makes ``done`` steps is logged."""
        run = self.config.run
        return done % run.log_every == 0 or done == run.steps

    def row(
        self, step: int, metrics: dict[str, torch.Tensor], per_process_keys: Iterable[str]
    ) -> dict[str, float]:
        """The log row of ``step`` from its metrics, the ``per_process_keys`` among them
        averaged over the processes, with the sampler's share and the time per step since the
        last row."""
        now = time.perf_counter()
        for key in per_process_keys:
            metrics[key] = self.accelerator.reduce(metrics[key], reduction="mean")
        row = {"step": step + 1, "train/lr": learning_rate(step, self.config.optim)}
        row.update({k: float(v) for k, v in metrics.items()})
        row.update(self._sampling())
        row.update(self._timing(now))
        return row

    def _sampling(self) -> dict[str, float]:
        """The share of the frames advantage sampling effectively draws from, and its
        temperature (nothing for the other samplers)."""
        if not isinstance(self.sampler, AdvantageSampler):
            return {}
        return {
            "train/sampled_frac": self.sampler.effective_fraction,
            "train/sampling_temperature": self.sampler.temperature,
        }

    def _timing(self, now: float) -> dict[str, float]:
        cfg = self.config
        elapsed = (now - self._tick) / cfg.run.log_every
        self._tick = now
        samples = cfg.data.batch_size * self.accelerator.num_processes
        return {"time/step_s": elapsed, "train/samples_per_s": samples / max(elapsed, 1e-9)}

    def write(self, row: Mapping[str, float]) -> None:
        """``row`` into the log, the trackers and the monitor, and its loss onto the bar."""
        if self._log is not None:
            self._log.write(json.dumps(row) + "\n")
            self._log.flush()
        for tracker in self._trackers:
            tracker.log(row, row["step"])
        if self._monitor is not None:
            self._monitor.log(row)
        self._bar.set_postfix(postfix(row))

    def advance(self) -> None:
        """One more step done, on the bar."""
        self._bar.update(1)


def postfix(row: Mapping[str, float]) -> dict[str, str]:
    """The progress bar's figures of a log row."""
    out = {"loss": f"{row['train/loss']:.4f}"}
    if "train/alpha" in row:
        out["alpha"] = f"{row['train/alpha']:.3g}"
        out["ess"] = f"{row['train/ess_frac']:.2f}"
    if "train/cond_rms" in row:
        out["cond"] = f"{row['train/cond_rms']:.3g}"
    return out
