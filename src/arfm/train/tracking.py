"""Experiment trackers beside train_log.jsonl: TensorBoard (``--run.tensorboard``) and Weights &
Biases (``--wandb.*``, as lerobot-train spells them).

Each receives every row written to train_log.jsonl, under the same names (``train/loss``,
``train/alpha``, ``time/step_s``, ...) at the same step. Their packages are imported only when a
tracker is asked for, and a missing package stops the run before any work (:func:`check`), with
the command that installs it.

Weights & Biases gets the run's configuration (``train_config.json``'s content) and the run
folder (``out``, absolute); its files go to ``OUT/wandb``. The run's id is kept in
``OUT/wandb_run.json``, so a ``--resume`` continues the same wandb run (wandb keeps the rows it
already had for the steps the resumed run logs again).
"""

from __future__ import annotations

import importlib.util
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from arfm.io import atomic_write_text

WANDB_RUN_FILE = "wandb_run.json"
TENSORBOARD_DIR = "tensorboard"


@dataclass(frozen=True)
class WandbConfig:
    """Weights & Biases logging (lerobot-train's --wandb.* options)."""

    enable: bool = False
    """Log train_log.jsonl's metrics, the configuration and the run folder to Weights & Biases (needs the wandb package)."""
    project: str = "arfm"
    """wandb project."""
    entity: str = ""
    """wandb entity: a team or user name (empty: your default entity)."""
    mode: Literal["online", "offline", "disabled"] | None = None
    """online: sync as the run goes; offline: keep the files in OUT/wandb (upload later with `wandb sync`); disabled: log nothing, wandb not imported; none: $WANDB_MODE, else online."""
    notes: str = ""
    """A note shown with the wandb run."""

    @property
    def active(self) -> bool:
        return self.enable and self.mode != "disabled"


class MissingPackage(RuntimeError):
    """A tracker was asked for whose package is not installed; the message says how to add it."""


def check(tensorboard: bool, wandb: WandbConfig) -> None:
    """Raise :class:`MissingPackage` when a requested tracker cannot be imported."""
    if tensorboard and importlib.util.find_spec("tensorboard") is None:
        raise MissingPackage(
            "--run.tensorboard true needs the tensorboard package, which is not installed: "
            "pip install tensorboard (or leave --run.tensorboard false; train_log.jsonl has "
            "every metric)"
        )
    if wandb.active and importlib.util.find_spec("wandb") is None:
        raise MissingPackage(
            "--wandb.enable true needs the wandb package, which is not installed: pip install "
            "wandb (or --wandb.mode disabled)"
        )


class TensorBoard:
    def __init__(self, out: Path):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(str(out / TENSORBOARD_DIR))

    def log(self, row: dict, step: int) -> None:
        for key, value in row.items():
            if key != "step":
                self.writer.add_scalar(key, value, step)

    def close(self) -> None:
        self.writer.close()


class Wandb:
    def __init__(self, cfg: WandbConfig, out: Path, config: dict, resume: bool):
        import wandb

        out = Path(os.path.abspath(out))
        record = out / WANDB_RUN_FILE
        run_id = None
        if resume and record.is_file():
            run_id = json.loads(record.read_text()).get("id")
        self.run = wandb.init(
            project=cfg.project,
            entity=cfg.entity or None,
            mode=cfg.mode,
            notes=cfg.notes or None,
            name=out.name,
            dir=str(out),
            config={**config, "out": str(out)},
            job_type="train",
            id=run_id,
            resume="allow" if run_id else None,
        )
        atomic_write_text(
            record, json.dumps({"id": self.run.id, "project": cfg.project}, indent=2) + "\n"
        )

    def log(self, row: dict, step: int) -> None:
        self.run.log({k: v for k, v in row.items() if k != "step"}, step=step)

    def close(self) -> None:
        self.run.finish()


def open_trackers(
    tensorboard: bool, wandb: WandbConfig, out: Path, config: dict, resume: bool
) -> list:
    """The trackers asked for, started (call :func:`check` first, before the work)."""
    trackers: list = []
    try:
        if tensorboard:
            trackers.append(TensorBoard(out))
        if wandb.active:
            trackers.append(Wandb(wandb, out, config, resume))
    except BaseException:
        for tracker in trackers:
            tracker.close()
        raise
    return trackers
