#!/bin/bash
# lane N: evaluate the ablation's 2000-step checkpoints at n_action_steps 5 and 10, sigma 0,
# evaluation seed 1 (not the bench's states), 10 episodes per task
cd /work/main
export MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
for unit in "$@"; do
  arm=${unit%:*}; s=${unit#*:}
  for nas in 10 5; do
    out=runs/probe-nas/$arm-s$s-nas$nas.json
    [ -f $out ] && continue
    .venv/bin/arfm eval --checkpoint runs/ablation/runs/goal/$arm/seed$s --suite goal \
      --episodes_per_task 10 --noise 0 --n_envs 40 --image_size 64 --seed 1 \
      --n_action_steps $nas --threads 1 --out $out
  done
done
