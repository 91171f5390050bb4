"""Named presets for whole training runs, one small file each (as openpi's _CONFIGS; docs/training.md).

Each preset documents its values; a preset for training the small built-in policy from scratch
uses a larger learning rate than the paper's fine-tuning values (every preset documents its own: docs/benchmark.md).
"""

from __future__ import annotations

import dataclasses

from arfm.core.settings import LEROBOT_SOLVER
from arfm.train.config import TrainConfig
from arfm.train.presets import bench, bench_pixels, demo, finetune, gpu, paper, pixels, tiny

PRESETS: dict[str, TrainConfig] = {
    "tiny": tiny.CONFIG,
    "demo": demo.CONFIG,
    "bench": bench.CONFIG,
    "pixels": pixels.CONFIG,
    "bench-pixels": bench_pixels.CONFIG,
    "gpu": gpu.CONFIG,
    "paper": paper.CONFIG,
    "finetune": finetune.CONFIG,
}

#: The preset of a run started without --preset: by the policy it trains.
DEFAULT_PRESETS = {"pi0_mini": "demo", "lerobot": "finetune"}


def default_preset(lerobot_kind: str) -> str:
    """The preset for a run without --preset: finetune for a LeRobot policy (``lerobot_kind``
    pi0, pi05 or smolvla), demo for pi0_mini (empty)."""
    return DEFAULT_PRESETS["lerobot" if lerobot_kind else "pi0_mini"]


def for_lerobot(preset: TrainConfig) -> TrainConfig:
    """``preset`` for a LeRobot policy: its lambda is LeRobot's (:data:`LEROBOT_SOLVER`, auto),
    whichever preset it is, as its optimiser is LeRobot's (the options given still override
    both); pi0_mini's presets calibrate lambda on pi0_mini's losses."""
    objective = dataclasses.replace(preset.objective, solver=LEROBOT_SOLVER)
    return dataclasses.replace(preset, objective=objective)


def get_preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]
