"""Does ReinboT's return prompt change the actions? A probe of a trained reinbot run.

    .venv/bin/python benchmarks/reinbot_conditioning.py RUN_DIR [STEP]

Draws the training batch of step STEP (default 0) of the run's own sampler, samples action
chunks for the same observations and noise with the 10th, 50th and 90th percentile of the
training return-to-go as the prompt and with the policy's own prediction, and reports the
distances between them relative to the mean distance between chunks of different observations
(normalised action units), the flow loss with the true labels against labels shuffled across
the batch, and the conditioning magnitude (``train/cond_rms``) along training. Writes
RUN_DIR/probe.json. The ReinboT figures of docs/results.md: results/reinbot/*.json.
"""

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import torch

from arfm.train.checkpoint import load_config, load_policy
from arfm.train.loop import Trainer

torch.set_num_threads(1)
run = Path(sys.argv[1])
cfg = load_config(run / "train_config.json")
with tempfile.TemporaryDirectory() as tmp:
    probe_cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, out=str(Path(tmp) / "x")))
    trainer = Trainer(probe_cfg, progress=False)
    batch, noise, t = trainer.make_batch(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
    batch["rtg"] = trainer.labels.lookup(batch["index"], "rtg")
    all_rtg = trainer.labels.lookup(trainer.store.index, "rtg").double()
policy, _ = load_policy(run)
policy.eval()
b = len(batch["rtg"])
q10, q50, q90 = (float(all_rtg.quantile(q)) for q in (0.1, 0.5, 0.9))
g = torch.Generator().manual_seed(0)
eps = torch.randn(b, policy.config.horizon, policy.config.action_dim, generator=g)


def act(rtg):  # normalised action units, so that every dimension counts alike
    return policy.normalizer.normalize("action", policy.sample_actions(batch, noise=eps, rtg=rtg))


def dist(x, y):  # RMS distance per chunk [..]
    return (x - y).square().mean(dim=(-1, -2)).sqrt()


pred, high, low, mid = act(None), act(q90), act(q10), act(q50)
between = dist(pred[:, None], pred[None]).sum() / (b * (b - 1))  # mean over pairs i != j
z_hat = policy.normalizer.normalize("rtg", policy.predict_rtg(batch)[:, None].double().float())
z_lab = policy.normalizer.normalize("rtg", batch["rtg"][:, None].float())
with torch.no_grad():
    true = policy.per_sample_loss(batch, noise=noise, time=t).mean()
    perm = torch.randperm(b, generator=g)
    shuffled = policy.per_sample_loss(
        dict(batch, rtg=batch["rtg"][perm]), noise=noise, time=t
    ).mean()
log = [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]
out = {
    "run": str(run),
    "frames": b,
    "rtg_q10_q50_q90": [q10, q50, q90],
    "gate_final": log[-1]["train/gate"],
    "cond_rms_at_steps": {
        r["step"]: round(r.get("train/cond_rms", float("nan")), 4)
        for r in log
        if r["step"] in (1, 10, 50, 100, 250, 500, 750, len(log))
    },
    "flow_loss_last50": sum(r["train/loss_mean"] for r in log[-50:]) / 50,
    "action_dist_between_observations": float(between),
    "q90_vs_q10": float(dist(high, low).mean()),
    "q90_vs_q10_relative": float(dist(high, low).mean() / between),
    "predicted_vs_q10_relative": float(dist(pred, low).mean() / between),
    "predicted_vs_q50_relative": float(dist(pred, mid).mean() / between),
    "z_hat_mean_minus_label_mean": float((z_hat - z_lab).mean()),
    "flow_loss_true_label": float(true),
    "flow_loss_shuffled_label": float(shuffled),
}
print(json.dumps(out, indent=1))
(run / "probe.json").write_text(json.dumps(out, indent=1))
