"""pixels: two 64-px cameras + proprio, from scratch on a CPU (slower than demo: about an hour).

Same schedule style as demo; the paper's image augmentation (docs/benchmark.md) on.
"""

from arfm.policies.settings import Pi0MiniConfig
from arfm.train.config import DataConfig, OptimConfig, RunConfig, TrainConfig

CONFIG = TrainConfig(
    preset="pixels",
    policy=Pi0MiniConfig(
        obs_mode="pixels",
        image_size=64,
        patch_size=8,
        horizon=20,
        n_action_steps=10,
        max_text_tokens=16,
        width=96,
        expert_width=64,
        depth=4,
        heads=4,
        head_dim=24,
    ),
    data=DataConfig(batch_size=32, augment=True),
    optim=OptimConfig(lr=3e-4, final_lr=3e-5, warmup_steps=200, decay_steps=5000),
    run=RunConfig(steps=5000, save_every=1000),
)
