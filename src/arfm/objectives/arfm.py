"""ARFM: w_i = softmax_i(alpha* R*_i), alpha* re-solved on every batch (paper Alg. 1-2, docs/algorithm.md).

    L^tau_1(theta) = sum_i w_i(alpha*) || v_theta(A^tau_i, o_i) - u(A^tau_i | A_i) ||^2
    alpha* = argmin_alpha  sigma_L^2 (e^{2 a^2 sigma_R^2} - e^{a^2 sigma_R^2}) - lam a sigma_R^2

The per-sample losses enter alpha* detached (only their variance matters) and the weights are
constants for the gradient: the gradient is that of a weighted flow-matching loss.

With ``solver.lam = "auto"`` the objective has running state (:mod:`arfm.core.lam_auto`): the
module ``state``, which the training loop moves to the device and checkpoints. Without it
``state`` is None, as for the other objectives.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch

from arfm.core.lam_auto import LamCalibrator
from arfm.core.settings import LAM_AUTO, AlphaSolverConfig
from arfm.core.weights import arfm_weights


@dataclass(frozen=True)
class AdaptiveReinforcedFlowMatching:
    solver: AlphaSolverConfig = field(default_factory=AlphaSolverConfig)
    """lambda, alpha range, bisection iterations and tolerance of Algorithm 1."""
    paper_exp_energy: bool = False
    """Use Algorithm 2's printed logits alpha* exp(R) instead of alpha* R (a typo, docs/algorithm.md)."""
    name: str = "arfm"
    needs_advantages: bool = True
    state: LamCalibrator | None = field(default=None, init=False, compare=False, repr=False)
    """lam auto's running statistics (None with a fixed lambda)."""

    def __post_init__(self) -> None:
        if self.solver.lam == LAM_AUTO:
            calibrator = LamCalibrator(self.solver.target_ess, self.solver.auto_decay)
            object.__setattr__(self, "state", calibrator)

    def weights(self, losses: torch.Tensor, advantages: torch.Tensor | None):
        if advantages is None:
            raise ValueError("arfm needs advantages (label the dataset with `arfm label`)")
        return arfm_weights(
            advantages,
            losses,
            paper_exp_energy=self.paper_exp_energy,
            check_finite=False,  # the loop checks the loss itself when it logs
            calibrator=self.state,
            **asdict(self.solver),
        )
