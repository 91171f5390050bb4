"""Named presets for whole training runs, one small file each (openpi's _CONFIGS, DESIGN.md).

Each preset documents its values; a preset for training the small built-in policy from scratch
uses a larger learning rate than the paper's fine-tuning values (every preset documents its own: docs/benchmark.md).
"""

from __future__ import annotations

from arfm.train.config import TrainConfig
from arfm.train.presets import bench, demo, gpu, paper, pixels, tiny

PRESETS: dict[str, TrainConfig] = {
    "tiny": tiny.CONFIG,
    "demo": demo.CONFIG,
    "bench": bench.CONFIG,
    "pixels": pixels.CONFIG,
    "gpu": gpu.CONFIG,
    "paper": paper.CONFIG,
}


def get_preset(name: str) -> TrainConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]
