"""What a training run is built from, checked before its first step: the paths it reads, the
dataset and its labels, the accelerator, the run folder's lock, the policy's starting weights,
the frame store and the sampler. :class:`arfm.train.loop.Trainer` puts them together.

Every check raises :class:`TrainingError` with what to do, before the run writes anything
besides its lock.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from arfm.data.chunks import FrameStore, Selection
from arfm.io import read_json_object
from arfm.locks import OutputBusyError, OutputLock
from arfm.train import checkpoint as ckpt_io
from arfm.train.config import TrainConfig
from arfm.train.errors import TrainingError
from arfm.train.sampling import AdvantageSampler, EpochSampler

if TYPE_CHECKING:
    from accelerate import Accelerator


# ---------------------------------------------------------------------- paths and folders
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


def check_out(out: Path, config: TrainConfig) -> None:
    """The run folder ``out`` is a folder (or none yet) outside the dataset."""
    if out.exists() and not out.is_dir():
        raise TrainingError(f"--out {out} is a file: give a folder for the run")
    if config.data.dataset:
        data, resolved = Path(config.data.dataset).resolve(), out.resolve()
        if resolved == data or data in resolved.parents:
            raise TrainingError(
                f"--out {out} is inside the dataset {data}: the run's files would change "
                "the dataset's folder; choose an output folder outside it"
            )


def missing_folders(path: Path) -> list[Path]:
    """``path`` and those of its parents that do not exist yet, innermost first."""
    missing = []
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    return missing


def acquire_lock(out: Path) -> OutputLock:
    """The run folder's lock, taken before anything is written into the folder."""
    try:
        return OutputLock(out, "arfm train").acquire()
    except OutputBusyError as err:
        raise TrainingError(str(err)) from None
    except OSError as err:
        raise TrainingError(f"cannot write into --out {out}: {err}") from None


# ---------------------------------------------------------------------- the dataset and labels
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


# ---------------------------------------------------------------------- the accelerator
def build_accelerator(config: TrainConfig) -> Accelerator:
    """The accelerator of the run: bf16 on a GPU under ``--run.mixed_precision auto``."""
    from accelerate import Accelerator

    mp = config.run.mixed_precision
    if mp == "auto":
        mp = "bf16" if torch.cuda.is_available() else "no"
    handlers = []
    if config.lerobot.kind:  # LeRobot's models hold parameters a step never uses (lm heads)
        from accelerate.utils import DistributedDataParallelKwargs

        handlers.append(DistributedDataParallelKwargs(find_unused_parameters=True))
    return Accelerator(
        mixed_precision=mp, cpu=not torch.cuda.is_available(), kwargs_handlers=handlers
    )


# ---------------------------------------------------------------------- the policy
def init_weights(policy, source: str) -> None:
    """--run.init_from: the weights of another pi0_mini run of the same architecture."""
    if not hasattr(policy, "load_weights"):
        raise ValueError(
            "--run.init_from starts pi0_mini from another run; a LeRobot policy starts from "
            "a pretrained folder with --policy.path"
        )
    ckpt = ckpt_io.resolve_checkpoint(Path(source))
    saved = read_json_object(ckpt / "config.json")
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


def check_policy_fits_data(p, store: FrameStore) -> None:
    """The dimensions and image size of the policy config ``p`` are the dataset's."""
    data = store.data
    dims = {"action": p.action_dim, p.state_key: p.state_dim}
    if p.obs_mode == "state":
        dims[p.env_state_key] = p.env_state_dim
    for key, dim in dims.items():
        if data[key].shape[1] != dim:
            raise TrainingError(
                f"the dataset's {key} has {data[key].shape[1]} dims, the policy expects {dim}: "
                f"set --policy.{'action_dim' if key == 'action' else 'state_dim' if key == p.state_key else 'env_state_dim'}"
            )
    for cam in store.camera_keys:
        size = store.image_sizes[cam]
        if size != p.image_size:
            raise TrainingError(f"{cam} images are {size} px, set --policy.image_size {size}")


# ---------------------------------------------------------------------- frames and sampling
def policy_keys(p) -> list[str]:
    """The dataset columns a policy reads, from its config (pi0_mini's or a LeRobot policy's)."""
    keys = [p.state_key]
    keys += list(p.cameras) if p.obs_mode == "pixels" else [p.env_state_key]
    return keys


def open_store(config: TrainConfig, p, progress: bool) -> FrameStore:
    """The training selection's frames of the columns the policy config ``p`` reads."""
    return FrameStore(
        config.data.dataset,
        policy_keys(p),
        p.horizon,
        Selection(config.data.tasks, config.data.episodes_per_task, config.profiles),
        progress=progress,
        camera_memory_gb=config.data.camera_memory_gb,
    )


def build_sampler(
    config: TrainConfig, labels, store: FrameStore, world: int
) -> AdvantageSampler | EpochSampler:
    """Which frames each step draws: by advantage (``--data.sampling advantage``), else seeded
    per-epoch permutations."""
    if config.data.sampling == "advantage":
        return AdvantageSampler(
            labels.advantages(store.index).double(),
            store.task_index,
            store.episode_index,
            config.data,
            world,
            config.run.seed,
        )
    return EpochSampler(len(store), config.data.batch_size, world, config.run.seed)
