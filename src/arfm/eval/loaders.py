"""Checkpoint loaders: how ``arfm eval --checkpoint CKPT`` turns a checkpoint into a policy.

A loader is a function ``(checkpoint: Path, *, device: str, seed: int) -> LoadedPolicy``,
registered in :data:`CHECKPOINT_LOADERS` by name as ``"module:function"`` (imported only when
used, so registering costs nothing). A new kind of checkpoint (e.g. a LeRobot pi0) adds one
entry here or calls :func:`register_checkpoint_loader`.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, NamedTuple

#: Loader name -> "module:function" of a checkpoint loader.
CHECKPOINT_LOADERS: dict[str, str] = {
    "arfm": "arfm.eval.loaders:load_trained",
}


class LoadedPolicy(NamedTuple):
    """A policy implementing :mod:`arfm.eval.protocol`, the camera image size it was trained on
    (None when it reads no cameras), and the suite and tasks of its training data (None when
    unknown): the runner's defaults."""

    policy: Any
    image_size: int | None
    suite: str | None = None
    tasks: tuple[str, ...] | None = None


def register_checkpoint_loader(name: str, target: str) -> None:
    """Register ``target`` ("module:function") as the checkpoint loader called ``name``."""
    if ":" not in target:
        raise ValueError(f"a loader target is 'module:function', got {target!r}")
    CHECKPOINT_LOADERS[name] = target


def load_checkpoint(
    checkpoint: str | Path, *, loader: str = "arfm", device: str = "cpu", seed: int = 0
) -> LoadedPolicy:
    """The evaluation policy stored at ``checkpoint``, loaded by the loader named ``loader``;
    ``seed`` seeds its sampling noise."""
    if loader not in CHECKPOINT_LOADERS:
        raise ValueError(
            f"no checkpoint loader {loader!r}; registered loaders: {', '.join(CHECKPOINT_LOADERS)}"
        )
    module, function = CHECKPOINT_LOADERS[loader].split(":")
    load = getattr(importlib.import_module(module), function)
    return load(Path(checkpoint), device=device, seed=seed)


def load_trained(checkpoint: Path, *, device: str, seed: int) -> LoadedPolicy:
    """A checkpoint of ``arfm train`` (a checkpoint folder, or a run's output folder for its
    newest checkpoint) — pi0_mini, its ReinboT variant or a LeRobot pi0 / pi05 / smolvla, as the
    folder says; also a LeRobot pretrained folder from elsewhere (then --suite is needed) — through :class:`arfm.eval.learned.FlowPolicyAdapter`."""
    from arfm.eval.learned import load_adapter

    adapter, train_config = load_adapter(checkpoint, seed=seed, device=device)
    config = adapter.policy.config
    suite, tasks = training_suite(train_config) if train_config is not None else (None, None)
    image_size = config.image_size if config.obs_mode == "pixels" else None
    return LoadedPolicy(adapter, image_size, suite, tasks)


def training_suite(train_config) -> tuple[str | None, tuple[str, ...] | None]:
    """Suite and tasks (Meta-World names) of the data a run trained on, from the dataset's
    ``meta/arfm_collection.json``; (None, None) when the dataset is gone or not collected here."""
    import json

    from arfm.data.episodes import COLLECTION_FILE
    from arfm.envs.suites import task_from_instruction

    path = Path(train_config.data.dataset) / COLLECTION_FILE
    if not path.is_file():
        return None, None
    record = json.loads(path.read_text())
    if record.get("merged_from"):  # several suites (a continual stage): the user names one
        return None, None
    tasks = tuple(t["name"] for t in record["tasks"])
    if train_config.data.tasks:  # a subset, by instruction or task index
        by_index = {str(t["task_index"]): t["name"] for t in record["tasks"]}
        tasks = tuple(by_index.get(t) or task_from_instruction(t) for t in train_config.data.tasks)
    return record["suite"], tasks
