"""Training-step cost of arfm and reinbot versus fm on pi0_mini, and throughput of a preset.

    .venv/bin/python benchmarks/train.py [--preset demo] [--device cpu|cuda] [--threads 2]

The same model, batch, noise and flow times go through a full step (forward, weights, backward,
clip, AdamW) with the fm weights (uniform) and with the arfm weights (Algorithm 1 every step);
reinbot runs the same step on pi0_mini's ReinboT variant (the same base weights, plus its RTG
tokens, head and gated fusion, and its return regression). The methods are interleaved round by
round so they see the same machine state; the ratios of median step times to fm are printed
(target for arfm <= 1.02), with samples/s. On a GPU it also prints peak memory, so the same
script is the prepared GPU check: ``--device cuda --preset gpu``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from arfm.core.reduce import weighted_loss
from arfm.objectives import AdaptiveReinforcedFlowMatching, FlowMatching, ReinboTFlowMatching
from arfm.policies.pi0_mini import Pi0Mini
from arfm.policies.reinbot import ReinboTPi0Mini
from arfm.train.optim import build_optimizer
from arfm.train.presets import PRESETS, get_preset


def fake_batch(policy_cfg, batch: int, device, gen: torch.Generator) -> dict:
    c = policy_cfg
    out = {
        c.state_key: torch.randn(batch, c.state_dim, generator=gen),
        "action": torch.randn(batch, c.horizon, c.action_dim, generator=gen),
        "action_is_pad": torch.zeros(batch, c.horizon, dtype=torch.bool),
        "task": ["pick up the puck and place it at the goal"] * batch,
        "rtg": torch.randn(batch, generator=gen),
    }
    if c.obs_mode == "state":
        out[c.env_state_key] = torch.randn(batch, c.env_state_dim, generator=gen)
    else:
        for cam in c.cameras:
            out[cam] = torch.rand(batch, 3, c.image_size, c.image_size, generator=gen)
    return {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="demo", choices=sorted(PRESETS))
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (CPU)")
    parser.add_argument("--batch", type=int, default=None, help="batch size (default: preset's)")
    parser.add_argument("--steps", type=int, default=20, help="timed steps per method and round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--bf16", action="store_true", help="bf16 autocast (GPU)")
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = get_preset(args.preset)
    batch_size = args.batch or cfg.data.batch_size
    torch.manual_seed(0)
    policy = Pi0Mini(cfg.policy).to(device)
    reinbot = ReinboTPi0Mini(cfg.policy).to(device)
    reinbot.load_state_dict(policy.state_dict(), strict=False)
    optimizer = build_optimizer(policy.parameters(), cfg.optim)
    reinbot_optimizer = build_optimizer(reinbot.parameters(), cfg.optim)
    gen = torch.Generator().manual_seed(0)
    batch = fake_batch(cfg.policy, batch_size, device, gen)
    noise = torch.randn(batch_size, cfg.policy.horizon, cfg.policy.action_dim, generator=gen).to(
        device
    )
    t = torch.rand(batch_size, generator=gen).to(device)
    advantages = torch.randn(batch_size, generator=gen).to(device)
    objectives = {
        "fm": (policy, FlowMatching(), optimizer),
        "arfm": (policy, AdaptiveReinforcedFlowMatching(), optimizer),
        "reinbot": (reinbot, ReinboTFlowMatching(), reinbot_optimizer),
    }

    def step(run) -> None:
        model, objective, opt = run
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16):
            per_sample, extras = model(batch, noise=noise, time=t)
        w, _ = objective.weights(per_sample.detach(), advantages)
        loss = weighted_loss(per_sample, w)
        if "aux_loss" in extras:
            loss = loss + extras["aux_loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip)
        opt.step()

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize()

    for name in objectives:  # warm-up
        for _ in range(3):
            step(objectives[name])
    sync()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = {name: [] for name in objectives}
    for _ in range(args.rounds):
        for name, run in objectives.items():
            per = []
            for _ in range(args.steps):
                t0 = time.perf_counter()
                step(run)
                sync()
                per.append(time.perf_counter() - t0)
            times[name].append(statistics.median(per))

    n_params = sum(p.numel() for p in policy.parameters())
    extra = sum(p.numel() for p in reinbot.parameters()) - n_params
    where = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"CPU, {args.threads} threads"
    )
    print(f"preset {args.preset}: pi0_mini {n_params / 1e6:.2f}M params, {cfg.policy.obs_mode} mode, "
          f"batch {batch_size}, chunk [{cfg.policy.horizon}, {cfg.policy.action_dim}], {where}")  # fmt: skip
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, s in med.items():
        print(f"  {name:<7} {s * 1e3:8.2f} ms/step   {batch_size / s:8.1f} samples/s")
    print(f"  ratio arfm / fm: {med['arfm'] / med['fm']:.3f}   (target <= 1.02)")
    print(f"  ratio reinbot / fm: {med['reinbot'] / med['fm']:.3f}   (ReinboT adds {extra} params)")
    if device.type == "cuda":
        print(f"  peak GPU memory: {torch.cuda.max_memory_allocated(device) / 2**30:.2f} GiB")


if __name__ == "__main__":
    main()
