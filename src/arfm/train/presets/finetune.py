"""finetune: post-training a LeRobot pi0 / pi05 / smolvla (`arfm train --policy.type lerobot:*`
picks it when --preset is not given).

The run as lerobot-train's defaults set it (batch 8 per process, 100k steps, a checkpoint every
20k); the optimiser and schedule are LeRobot's preset for the policy, applied on top of these
values and fitted to the run's length as lerobot-train fits them (--lerobot.optimizer_preset; the
AdamW values here, the paper's, are what remains with it off). ARFM's lambda is auto
(:data:`arfm.core.settings.LEROBOT_SOLVER`: the paper's 5e-4 would keep alpha* at alpha_min on these
losses, i.e. plain flow matching), calibrated to an ESS fraction of 0.8. The paper's image
augmentation stays on (docs/benchmark.md). The pi0_mini fields are unused by a LeRobot policy.
"""

from arfm.core.settings import LEROBOT_SOLVER
from arfm.train.config import DataConfig, ObjectiveConfig, OptimConfig, RunConfig, TrainConfig

CONFIG = TrainConfig(
    preset="finetune",
    data=DataConfig(batch_size=8),
    optim=OptimConfig(),
    objective=ObjectiveConfig(solver=LEROBOT_SOLVER),
    run=RunConfig(steps=100_000, save_every=20_000),
)
