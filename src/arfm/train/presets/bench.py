"""bench: the demo's state-mode pi0_mini with the settings of its learning curve, for `arfm bench`.

The demo's architecture (0.54M parameters) and peak learning rate (3e-4 after 100 warm-up
steps), then a *flat* learning rate and an EMA of the weights (decay 0.999, warmed up) that
evaluation uses: the settings of ``benchmarks/learning_curve.py``, under which the checkpoint at
step s is a run of s steps, so a length chosen from the curve is a run of that length (8000
here; the bench presets set their own, BENCH_STEPS), and a run can be lengthened later on --resume with an unchanged configuration.
"""

import dataclasses

from arfm.train.config import OptimConfig, RunConfig
from arfm.train.presets import demo

CONFIG = dataclasses.replace(
    demo.CONFIG,
    preset="bench",
    optim=OptimConfig(lr=3e-4, final_lr=3e-4, warmup_steps=100, decay_steps=1, ema_decay=0.999),
    run=RunConfig(steps=8000, save_every=1000),
)
