"""Which policy a run trains, and which class reads a saved one: the two choices, in one place.

pi0_mini and its ReinboT variant are told apart by the ``policy`` field their ``save_pretrained``
writes into ``config.json`` (:data:`POLICY_TYPES`); a LeRobot policy's folder is a LeRobot
pretrained folder, recognised by the ``arfm_lerobot.json`` beside it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from arfm.io import read_json_object
from arfm.objectives.registry import get_method
from arfm.policies.lerobot.factory import is_lerobot_folder
from arfm.policies.pi0_mini import Pi0Mini
from arfm.policies.recap import RecapPi0Mini
from arfm.policies.reinbot import ReinboTPi0Mini
from arfm.train.config import TrainConfig

#: ``config.json``'s ``policy`` field -> the class whose ``from_pretrained`` reads the folder.
POLICY_TYPES: dict[str, type] = {
    Pi0Mini.name: Pi0Mini,
    ReinboTPi0Mini.name: ReinboTPi0Mini,
    RecapPi0Mini.name: RecapPi0Mini,
}


def build_policy(
    config: TrainConfig, work_dir: str | Path | None = None, device: str | torch.device = "cpu"
) -> nn.Module:
    """The policy a run starts from (seed the global RNG first for new weights): pi0_mini, its
    ReinboT variant, or a LeRobot policy fitted to the run's dataset (``work_dir`` holds what a
    tiny one needs beside its checkpoints; a LeRobot policy is built on ``device``, pi0_mini on
    the CPU)."""
    if config.lerobot.kind:
        from arfm.policies.lerobot.factory import build

        return build(config.lerobot, config.data.dataset, device=device, work_dir=work_dir)
    variant = get_method(config.objective.method).policy
    if variant == ReinboTPi0Mini.name:
        return ReinboTPi0Mini(config.policy, config.objective.reinbot)
    if variant == RecapPi0Mini.name:
        return RecapPi0Mini(config.policy, config.objective.recap)
    return Pi0Mini(config.policy)


def load_pretrained(directory: str | Path, device: str | torch.device = "cpu") -> nn.Module:
    """The policy saved in ``directory`` (``config.json`` + weights), of whatever type it is, on
    ``device``."""
    directory = Path(directory)
    if is_lerobot_folder(directory):
        from arfm.policies.lerobot.factory import load

        return load(directory, device=device)
    kind = read_json_object(directory / "config.json").get("policy")
    if kind not in POLICY_TYPES:
        raise ValueError(
            f"{directory} holds a policy of unknown type {kind!r}; known: {', '.join(POLICY_TYPES)}"
        )
    return POLICY_TYPES[kind].from_pretrained(directory, device=device)
