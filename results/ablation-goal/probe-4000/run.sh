#!/bin/bash
# lane: continue copies of the ablation's 2000-step runs to 4000 steps (flat schedule + EMA: the
# same run as a 4000-step one), then evaluate as runs/probe-nas (eval seed 1, nas 5, sigma 0)
cd /work/main
export MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
for unit in "$@"; do
  arm=${unit%:*}; s=${unit#*:}
  dst=runs/probe-long/$arm-s$s
  [ -d $dst ] || cp -r runs/ablation/runs/goal/$arm/seed$s $dst
  .venv/bin/python - "$dst" <<'PY'
import dataclasses, sys
from pathlib import Path
from arfm.train.checkpoint import load_config
from arfm.train.loop import Trainer
out = Path(sys.argv[1])
cfg = load_config(out / "train_config.json")
cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=4000, out=str(out)))
Trainer(cfg, resume=True, progress=False).fit()
PY
  res=runs/probe-long/$arm-s$s-steps4000-nas5.json
  [ -f $res ] || .venv/bin/arfm eval --checkpoint $dst --suite goal --episodes_per_task 10 --noise 0 \
      --n_envs 40 --image_size 64 --seed 1 --n_action_steps 5 --threads 1 --out $res
done
