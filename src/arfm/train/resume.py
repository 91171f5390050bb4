"""Where a run resumes from: the checkpoint it continues, the checks that it may, and its state.

``--resume`` continues a run exactly: the checkpoint's configuration must be this one but for the
length of the run (and where its metrics go besides the training log), the dataset must hold the
data the run trained on (its content fingerprint, wherever the folder is now), and the training
log is cut back to the checkpoint's step before the run appends to it. A fresh run refuses a
folder that holds a run already.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import torch

from arfm import config as cfg_io
from arfm.train import checkpoint as ckpt_io
from arfm.train.config import TrainConfig
from arfm.train.errors import TrainingError
from arfm.train.optim import EMA


@dataclass(frozen=True)
class ResumePoint:
    """The checkpoint a resumed run continues and its training state, read once."""

    checkpoint: Path
    state: dict

    @property
    def step(self) -> int:
        return int(self.state["step"])

    @property
    def threads(self) -> int | None:
        """The thread count the run started with (a resumed run keeps it)."""
        return self.state.get("threads")

    def check_processes(self, processes: int, out: Path) -> None:
        """Refuse to go on with another number of processes than the run's: the global batch
        (processes x batch size) and each step's place in the data stream depend on it, so the
        run would skip or repeat data and take other steps. A checkpoint without the record
        (one process, or an older arfm) is not checked."""
        recorded = self.state.get("processes")
        if recorded is not None and int(recorded) != processes:
            raise TrainingError(
                f"--resume: the run in {out} trained with {recorded} process(es), this one has "
                f"{processes}: its global batch and its place in the data depend on that. Resume "
                f"with {recorded} (accelerate launch --num_processes {recorded}), or start a new "
                "run in another --out"
            )


def refuse_existing_run(out: Path) -> None:
    """A fresh run into ``out`` is refused when ``out`` holds a run's checkpoints already."""
    if ckpt_io.has_last(out / ckpt_io.CHECKPOINTS):
        raise TrainingError(
            f"{out} already holds a run: pass --resume to continue it, or choose another --out"
        )


def find_resume_point(out: Path, config: TrainConfig) -> ResumePoint:
    """The last checkpoint of the run in ``out`` and its training state, once it is checked that
    ``config`` continues that run."""
    ckpt = _last_checkpoint(out)
    saved_path = out / ckpt_io.CONFIG_FILE
    if not saved_path.is_file():
        raise TrainingError(
            f"--resume: {out} has no {ckpt_io.CONFIG_FILE}: it is not a run folder of arfm train"
        )
    saved = ckpt_io.load_config(saved_path)
    state = ckpt_io.load_training_state(ckpt)
    _check_steps(out, config, ckpt_io.checkpoint_step(ckpt))
    _check_same_config(out, config, saved, state)
    return ResumePoint(ckpt, state)


def _last_checkpoint(out: Path) -> Path:
    try:
        ckpt = ckpt_io.resolve_checkpoint(out)
    except (FileNotFoundError, ValueError) as err:
        raise TrainingError(f"--resume: {err}") from err
    if ckpt_io.is_old_layout(ckpt):
        raise TrainingError(
            f"--resume: {out} holds checkpoints of arfm's earlier layout ({ckpt.name}), "
            f"which --resume does not continue (checkpoints are now {ckpt_io.CHECKPOINTS}/"
            f"NNNNNN/{{{ckpt_io.PRETRAINED},{ckpt_io.STATE_DIR}}}, LeRobot's layout): train "
            f"the run again in a new --out; its checkpoints still load for `arfm eval "
            f"--checkpoint {out}` and --run.init_from"
        )
    return ckpt


def _check_steps(out: Path, config: TrainConfig, at: int) -> None:
    if config.run.steps < at:
        raise TrainingError(
            f"--resume: the run in {out} is at step {at} already; --steps "
            f"{config.run.steps} is below it (pass --steps {at} or more to go on)"
        )


def as_saved(config: TrainConfig, saved: TrainConfig, state: dict) -> TrainConfig:
    """``config`` with what may differ from a saved run that it continues set to the saved
    run's: the length of the run, where its metrics go besides train_log.jsonl, its folder
    (run.out: a run folder may move), its thread count, and the dataset's folder where it holds
    the same data. ``config`` continues the run exactly where the result equals ``saved``."""
    run = dataclasses.replace(
        config.run, steps=saved.run.steps, out=saved.run.out, threads=saved.run.threads,
        tensorboard=saved.run.tensorboard,
    )  # fmt: skip
    mine = dataclasses.replace(config, run=run, wandb=saved.wandb)
    if same_dataset(mine.data.dataset, saved.data.dataset, state):
        mine = dataclasses.replace(
            mine, data=dataclasses.replace(mine.data, dataset=saved.data.dataset)
        )
    return mine


def _check_same_config(out: Path, config: TrainConfig, saved: TrainConfig, state: dict) -> None:
    """Only the length of the run (and where its metrics go besides train_log.jsonl) may change
    on resume; anything else would not be "exact" (:func:`as_saved`)."""
    mine = as_saved(config, saved, state)
    if mine != saved:
        was, now = cfg_io.flatten(saved), cfg_io.flatten(mine)
        diffs = [f"--{k} ({was[k]!r} in the run, {now[k]!r} now)" for k in was if was[k] != now[k]]
        raise TrainingError(
            f"--resume: {'; '.join(diffs)} differ from the run in {out}; only --steps "
            f"and the tracker options may change (its configuration is in "
            f"{out / ckpt_io.CONFIG_FILE})"
        )


def same_dataset(mine: str, saved: str, state: dict) -> bool:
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


def restore_state(
    point: ResumePoint,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    ema: EMA | None,
    objective_state: torch.nn.Module | None,
) -> None:
    """Load the checkpoint's weights, EMA, optimiser, objective state and random state."""
    model.load_weights(point.checkpoint)  # the pretrained folder's: the EMA when the run keeps one
    if ema is not None:
        ema.load_state_dict(model.state_dict())
        ema.load_state_dict(ckpt_io.load_float32_ema(point.checkpoint))  # a 16-bit model's
        ckpt_io.load_training_weights(model, point.checkpoint)
    optimizer.load_state_dict(point.state["optimizer"])
    if objective_state is not None:
        objective_state.load_state_dict(point.state["objective"])
    ckpt_io.restore_rng(point.state["rng"])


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
