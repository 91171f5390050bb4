"""Regenerate the golden numbers of pi0_mini and its ReinboT variant (run from the repo root).

    .venv/bin/python -m tests.objectives.golden.make_golden

A seeded pi0_mini (state and pixels mode) and a seeded ReinboT variant take one training step's
worth of computation on a seeded batch: the per-sample flow-matching losses, the weights of every
objective on them, the weighted loss and the gradient's norm (in all and per top-level module).
``tests/objectives/test_golden.py`` recomputes them and compares with ``pi0_mini.json``: a change
of the model's or the objectives' numerics fails it. Regenerate only for a change that is meant
to alter the numbers, and say so in the commit.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from arfm.core.reduce import weighted_loss
from arfm.objectives import (
    AdaptiveReinforcedFlowMatching,
    FlowMatching,
    ReinboTFlowMatching,
    RewardWeightedRegression,
)
from arfm.policies import Pi0Mini, Pi0MiniConfig
from arfm.policies.reinbot import ReinboTPi0Mini

GOLDEN = Path(__file__).parent / "pi0_mini.json"
B = 6
CONFIG = Pi0MiniConfig(
    obs_mode="state", horizon=6, n_action_steps=3, max_text_tokens=12,
    width=32, expert_width=24, depth=2, heads=2, head_dim=8, mlp_ratio=2.0,
)  # fmt: skip
OBJECTIVES = {
    "fm": FlowMatching(),
    "rwr": RewardWeightedRegression(beta=1.0),
    "arfm": AdaptiveReinforcedFlowMatching(
        dataclasses.replace(AdaptiveReinforcedFlowMatching().solver, lam=0.05)
    ),  # an interior alpha*: the solver's numerics matter
}


def batch(config: Pi0MiniConfig) -> tuple[dict, torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(7)
    out = {
        "observation.state": torch.randn(B, config.state_dim, generator=g),
        "observation.environment_state": torch.randn(B, config.env_state_dim, generator=g),
        "task": ["push the puck", "open the drawer now", "reach"] * (B // 3),
        "action": torch.randn(B, config.horizon, config.action_dim, generator=g),
        "action_is_pad": torch.zeros(B, config.horizon, dtype=torch.bool),
        "rtg": torch.randn(B, generator=g),
    }
    out["action_is_pad"][0, -2:] = True  # a chunk padded past its episode's end
    for cam in config.cameras:
        out[cam] = torch.rand(B, 3, config.image_size, config.image_size, generator=g)
    noise = torch.randn(B, config.horizon, config.action_dim, generator=g)
    time = torch.rand(B, generator=g) * 0.999 + 0.001
    advantages = torch.randn(B, generator=g)
    return out, noise, time, advantages


def _grad_norms(model: torch.nn.Module) -> dict[str, float]:
    norms: dict[str, list[torch.Tensor]] = {}
    for name, p in model.named_parameters():
        if p.grad is not None:
            norms.setdefault(name.split(".")[0], []).append(p.grad.detach().double().square().sum())
    out = {k: float(torch.stack(v).sum().sqrt()) for k, v in sorted(norms.items())}
    out["total"] = float(sum(torch.stack(v).sum() for v in norms.values()).sqrt())
    return out


def case(model: torch.nn.Module, objectives: dict) -> dict:
    data, noise, time, advantages = batch(model.config)
    out: dict = {}
    for name, objective in objectives.items():
        model.zero_grad(set_to_none=True)
        per_sample, extras = model(data, noise=noise, time=time)
        weights, stats = objective.weights(per_sample.detach(), advantages)
        loss = weighted_loss(per_sample, weights)
        if "aux_loss" in extras:
            loss = loss + extras["aux_loss"]
        loss.backward()
        out[name] = {
            "per_sample": per_sample.detach().double().tolist(),
            "weights": weights.double().tolist(),
            "loss": float(loss.detach()),
            "grad_norm": _grad_norms(model),
            **({"alpha": float(stats["alpha"])} if "alpha" in stats else {}),
            **({"aux_loss": float(extras["aux_loss"].detach())} if "aux_loss" in extras else {}),
        }
    return out


def compute() -> dict:
    """Every golden number, computed now (one thread: the sums' order is fixed)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cases = {}
        for mode in ("state", "pixels"):
            config = dataclasses.replace(CONFIG, obs_mode=mode, image_size=16, patch_size=8)
            torch.manual_seed(0)
            cases[f"pi0_mini_{mode}"] = case(Pi0Mini(config).train(), OBJECTIVES)
        torch.manual_seed(0)
        reinbot = ReinboTPi0Mini(CONFIG).train()
        cases["reinbot_state"] = case(reinbot, {"reinbot": ReinboTFlowMatching()})
        return cases
    finally:
        torch.set_num_threads(threads)


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(compute(), indent=1) + "\n")
    print(f"wrote {GOLDEN}")
