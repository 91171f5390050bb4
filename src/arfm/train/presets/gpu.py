"""gpu: a larger pixels-mode pi0_mini for one GPU (bf16 autocast), 50-step chunks as in the paper."""

from arfm.policies.settings import Pi0MiniConfig
from arfm.train.config import DataConfig, OptimConfig, RunConfig, TrainConfig

CONFIG = TrainConfig(
    preset="gpu",
    policy=Pi0MiniConfig(
        obs_mode="pixels",
        image_size=64,
        patch_size=8,
        horizon=50,
        n_action_steps=10,
        max_text_tokens=16,
        width=384,
        expert_width=256,
        depth=8,
        heads=8,
        head_dim=48,
    ),
    data=DataConfig(batch_size=64, augment=True),
    optim=OptimConfig(lr=2e-4, final_lr=2e-5, warmup_steps=1000, decay_steps=30000),
    run=RunConfig(steps=30000, save_every=2000),
)
