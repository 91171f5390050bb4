"""paper: the paper's fine-tuning hyperparameters (docs/benchmark.md) on the default pi0_mini.

Batch 16, H = 50, AdamW (0.9, 0.95, eps 1e-8, wd 1e-10), clip 10, cosine 1k warm-up / 30k decay,
2.5e-5 -> 2.5e-6, lam 5e-4, M 20, alpha in [0.01, 5], 40k steps (LIBERO). Meant for fine-tuning
a trained checkpoint, not for training from scratch.
"""

from arfm.policies.settings import Pi0MiniConfig
from arfm.train.config import DataConfig, OptimConfig, RunConfig, TrainConfig

CONFIG = TrainConfig(
    preset="paper",
    policy=Pi0MiniConfig(obs_mode="pixels", horizon=50),
    data=DataConfig(batch_size=16),
    optim=OptimConfig(),
    run=RunConfig(steps=40000, save_every=5000),
)
