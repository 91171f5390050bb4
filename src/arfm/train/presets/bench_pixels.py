"""bench-pixels: the pixels preset's policy (two 64-px cameras + proprio) with the bench preset's
optimisation, for `arfm bench` in pixels mode (bench preset pixels-demo4).

The pixels architecture and batch (32; a step costs about 4.5 times a state-mode step of batch
64 on one CPU thread, docs/benchmark.md) with the paper's image augmentation, and bench's flat
learning rate (3e-4 after 100 warm-up steps) with an EMA of the weights (0.999) that evaluation
uses: the checkpoint at step s is a run of s steps, so a learning curve chooses its length and
a run can be lengthened on --resume.
"""

import dataclasses

from arfm.train.presets import bench, pixels

CONFIG = dataclasses.replace(
    pixels.CONFIG,
    preset="bench-pixels",
    optim=bench.CONFIG.optim,
    run=dataclasses.replace(bench.CONFIG.run, steps=4000),
)
