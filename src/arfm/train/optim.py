"""AdamW and the cosine-with-warm-up schedule (LeRobot's pi0 preset shape, docs/benchmark.md)."""

from __future__ import annotations

import math

import torch

from arfm.train.config import OptimConfig


def learning_rate(step: int, cfg: OptimConfig) -> float:
    """Linear warm-up from lr/(warmup+1) to lr, then cosine to final_lr at decay_steps, then flat."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / (cfg.warmup_steps + 1)
    progress = min(step, cfg.decay_steps) / cfg.decay_steps
    cosine = 0.5 * (1 + math.cos(math.pi * progress))
    return cfg.final_lr + (cfg.lr - cfg.final_lr) * cosine


def build_optimizer(params, cfg: OptimConfig) -> torch.optim.Optimizer:
    return torch.optim.AdamW(
        params,
        lr=learning_rate(0, cfg),
        betas=(cfg.beta1, cfg.beta2),
        eps=cfg.eps,
        weight_decay=cfg.weight_decay,
    )


def set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


class EMA:
    """An exponential moving average of a model's floating-point parameters and buffers.

    Update n (1-based) uses the decay ``min(decay, (1 + n) / (10 + n))``: early in a run the
    average follows the weights closely instead of dragging the random initialisation along for
    1 / (1 - decay) steps, so that the EMA of a short run (or an early checkpoint of a long one)
    is not worse than its raw weights; from n = 9 / (1 - decay) - 10 on it is the plain EMA.

    The average of a bfloat16 or float16 weight is kept in float32: a step of (1 - decay) times
    a small change is below half a unit in the last place of a 16-bit float, so an average in
    the weights' own precision would round every update away and stay near the early weights.
    """

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: _averaged(v) for k, v in model.state_dict().items()}

    def decay_at(self, n: int) -> float:
        """The decay of update n (1-based)."""
        return min(self.decay, (1 + n) / (10 + n))

    @torch.no_grad()
    def update(self, model: torch.nn.Module, n: int) -> None:
        """Update n (1-based: the step just taken) of the average towards ``model``'s weights."""
        d = self.decay_at(n)
        for k, v in model.state_dict().items():
            if v.is_floating_point():
                average = self.shadow[k]
                average.lerp_(v.detach().to(average.dtype), 1 - d)
            else:
                self.shadow[k].copy_(v)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.shadow

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for k, v in state.items():
            self.shadow[k].copy_(v)


def _averaged(weight: torch.Tensor) -> torch.Tensor:
    """The EMA's copy of a weight: float32 for a 16-bit float weight, else its own dtype."""
    if weight.dtype in (torch.bfloat16, torch.float16):
        return weight.detach().to(torch.float32, copy=True)
    return weight.detach().clone()
