"""Reward-weighted regression on the flow loss: w_i = softmax_i(R*_i / beta) (docs/algorithm.md).

The fixed-temperature baseline: ARFM with a constant alpha = 1 / beta, so that comparing the two
isolates what the adaptive alpha* adds.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from arfm.core.weights import fixed_alpha_weights, weight_stats


@dataclass(frozen=True)
class RewardWeightedRegression:
    beta: float = 1.0
    """Temperature; 1 on standardised advantages is their standard deviation."""
    name: str = "rwr"
    needs_advantages: bool = True

    def __post_init__(self) -> None:
        if not self.beta > 0:
            raise ValueError(f"rwr beta must be > 0, got {self.beta}")

    def weights(self, losses: torch.Tensor, advantages: torch.Tensor | None):
        if advantages is None:
            raise ValueError("rwr needs advantages (label the dataset with `arfm label`)")
        w = fixed_alpha_weights(advantages, 1.0 / self.beta, check_finite=False)
        stats = weight_stats(w)
        stats["alpha"] = torch.full((), 1.0 / self.beta, device=w.device)
        return w, stats
