"""tiny: trains in seconds on a CPU, for tests. A 2-layer, 32-wide state-mode pi0_mini."""

from arfm.policies.settings import Pi0MiniConfig
from arfm.train.config import DataConfig, OptimConfig, RunConfig, TrainConfig

CONFIG = TrainConfig(
    preset="tiny",
    policy=Pi0MiniConfig(
        obs_mode="state",
        horizon=8,
        n_action_steps=4,
        max_text_tokens=12,
        width=32,
        expert_width=32,
        depth=2,
        heads=2,
        head_dim=16,
        mlp_ratio=2.0,
    ),
    data=DataConfig(batch_size=8),
    optim=OptimConfig(lr=1e-3, final_lr=1e-4, warmup_steps=5, decay_steps=200),
    run=RunConfig(steps=50, save_every=25),
)
