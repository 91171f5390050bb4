"""demo: state mode, trains in a few minutes on 2 CPU cores (the bench presets state-goal4,
state-goal and state; `arfm demo` uses `bench`).

From scratch, so a larger learning rate than the paper's fine-tuning (3e-4 peak, 100 warm-up
steps, cosine to 3e-5 over the run); chunks of 20 actions executed 10 at a time (Meta-World runs
at 80 Hz: 20 steps are a quarter second).
"""

from arfm.policies.settings import Pi0MiniConfig
from arfm.train.config import DataConfig, OptimConfig, RunConfig, TrainConfig

CONFIG = TrainConfig(
    preset="demo",
    policy=Pi0MiniConfig(
        obs_mode="state",
        horizon=20,
        n_action_steps=10,
        max_text_tokens=16,
        width=64,
        expert_width=64,
        depth=3,
        heads=4,
        head_dim=16,
        mlp_ratio=4.0,
    ),
    data=DataConfig(batch_size=64),
    optim=OptimConfig(lr=3e-4, final_lr=3e-5, warmup_steps=100, decay_steps=2000),
    run=RunConfig(steps=2000, save_every=500),
)
