"""What a training objective is: per-sample losses [B] (+ advantages [B]) -> weights [B] + logs.

Every objective weights the same per-sample flow-matching losses and the loop reduces them with
:func:`arfm.core.reduce.weighted_loss`; objectives differ only in the weights. A term that is not
a weighting of the flow loss (reinbot's return regression) belongs to the policy that predicts
it and reaches the loop as the policy's ``aux_loss`` (:mod:`arfm.policies.protocol`).

An objective whose weights depend on earlier batches (arfm with ``lam auto``) keeps that state in
a ``torch.nn.Module`` attribute ``state``; the loop moves it to the device and saves it with
each checkpoint (:func:`objective_state`). Objectives without one need not define it.
"""

from __future__ import annotations

from typing import Protocol

import torch


class Objective(Protocol):
    name: str
    needs_advantages: bool

    def weights(
        self, losses: torch.Tensor, advantages: torch.Tensor | None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Weights [B] normalised over the global batch (detached) and 0-dim diagnostics."""
        ...


def objective_state(objective: Objective) -> torch.nn.Module | None:
    """The objective's running state (a module with buffers), or None when it is stateless."""
    return getattr(objective, "state", None)
