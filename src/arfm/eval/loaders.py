"""How ``arfm eval --checkpoint CKPT`` turns a checkpoint into a policy: :func:`load_checkpoint`,
for every checkpoint ``arfm train`` writes (pi0_mini, its ReinboT variant, LeRobot's pi0 / pi05 /
smolvla) and for LeRobot pretrained folders.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple


class LoadedPolicy(NamedTuple):
    """A policy implementing :mod:`arfm.eval.protocol`, the camera image size it was trained on
    (None when it reads no cameras), and the suite and tasks of its training data (None when
    unknown): the runner's defaults."""

    policy: Any
    image_size: int | None
    suite: str | None = None
    tasks: tuple[str, ...] | None = None


def torch_device(name: str) -> str:
    """A --device value: ``auto`` is cuda when there is a GPU, else cpu; others as given, once
    torch reads them as a device this machine has (a ValueError naming the fix otherwise)."""
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(
            f"--device {name}: not a torch device; give auto, cpu, cuda or cuda:N"
        ) from None
    if device.type == "cuda":
        count = torch.cuda.device_count()
        if count == 0:
            raise ValueError(f"--device {name}: this machine has no CUDA GPU; give auto or cpu")
        if device.index is not None and device.index >= count:
            raise ValueError(f"--device {name}: this machine has {count} CUDA GPU(s) (cuda:0 ...)")
    return name


def load_checkpoint(
    checkpoint: str | Path, *, device: str = "cpu", seed: int = 0, n_action_steps: int | None = None
) -> LoadedPolicy:
    """The evaluation policy stored at ``checkpoint`` (a checkpoint folder, its
    ``pretrained_model``, or a run's output folder for its newest checkpoint) — pi0_mini, its ReinboT variant or a LeRobot pi0 / pi05 /
    smolvla, as the folder says; also a LeRobot pretrained folder from elsewhere (then --suite is
    needed) — through :class:`arfm.eval.learned.FlowPolicyAdapter`; ``seed`` seeds its sampling
    noise, and ``n_action_steps`` (none: the policy's) is how many actions of a chunk it returns
    (refused above the policy's horizon)."""
    from arfm.eval.learned import load_adapter

    adapter, train_config = load_adapter(
        Path(checkpoint), seed=seed, device=torch_device(device), n_action_steps=n_action_steps
    )
    config = adapter.policy.config
    suite, tasks = training_suite(train_config) if train_config is not None else (None, None)
    image_size = config.image_size if config.obs_mode == "pixels" else None
    return LoadedPolicy(adapter, image_size, suite, tasks)


def training_suite(train_config) -> tuple[str | None, tuple[str, ...] | None]:
    """Suite and tasks (Meta-World names) of the data a run trained on, from the dataset's
    ``meta/arfm_collection.json``; (None, None) when the dataset is gone or not collected here."""
    from arfm.data.episodes import COLLECTION_FILE
    from arfm.envs.suites import task_from_instruction
    from arfm.io import read_json_object

    path = Path(train_config.data.dataset) / COLLECTION_FILE
    if not path.is_file():
        return None, None
    record = read_json_object(path)
    if record.get("merged_from"):  # several suites (a continual stage): the user names one
        return None, None
    tasks = tuple(t["name"] for t in record["tasks"])
    if train_config.data.tasks:  # a subset, by instruction or task index
        by_index = {str(t["task_index"]): t["name"] for t in record["tasks"]}
        tasks = tuple(by_index.get(t) or task_from_instruction(t) for t in train_config.data.tasks)
    return record["suite"], tasks
