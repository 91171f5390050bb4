"""ReinboT on the flow model (docs/training.md, "The ReinboT baseline"; the paper's "Code Appendix"; ReinboT, Zhang et al. 2025).

ReinboT predicts the return-to-go it can expect from an observation and conditions the actions
on that prediction. On a flow policy the training loss has two terms:

    L(theta) = (1/B) sum_i L_flow,i(theta)                                  uniform weights, as fm
             + w_rtg (1/B) sum_i |m - 1(u_i < 0)| u_i^2,  u_i = z_i - z_hat_i(theta)

z_i is the labelled return-to-go G_i of sample i, normalised with the training data's mean and
standard deviation; z_hat_i the model's prediction from the observation alone. The second term is
expectile regression (as in IQL, Kostrikov et al. 2022): with m = 0.9 an under-prediction costs
nine times an over-prediction, so z_hat approaches the 0.9-expectile of the returns seen from
similar observations — a high return that the data still supports. The flow term trains the
actions conditioned on the sample's own labelled return z_i (teacher forcing, as Decision
Transformer); at inference the policy conditions them on its own z_hat (Reinformer's
in-distribution maximum return), so no return has to be prompted, though one can be.

The flow term is weighted here (uniformly); the expectile term comes from the policy
(:class:`arfm.policies.reinbot.ReinboTPi0Mini`, which owns z_hat) as its ``aux_loss``, already
multiplied by w_rtg, and the training loop adds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from arfm.core.weights import uniform_weights, weight_stats


def expectile_loss(pred: torch.Tensor, target: torch.Tensor, expectile: float) -> torch.Tensor:
    """|m - 1(u < 0)| u^2 with u = target - pred, per sample (same shape as ``pred``).

    m = 0.5 is half the squared error; its minimiser over a distribution of targets is the
    mean. For m in (0, 1) the minimiser is the m-expectile: the e with
    m E[(y - e)_+] = (1 - m) E[(e - y)_+].
    """
    if pred.shape != target.shape:
        raise ValueError(
            f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must have one shape"
        )
    if not 0 < expectile < 1:
        raise ValueError(f"expectile must be in (0, 1), got {expectile}")
    u = target - pred
    # Under-predictions (u > 0) weigh m, over-predictions 1 - m.
    weight = torch.where(u < 0, 1.0 - expectile, expectile).to(u.dtype)
    return weight * u.square()


@dataclass(frozen=True)
class ReinboTFlowMatching:
    """The flow term of ReinboT: every sample counts the same (the RTG term is the policy's)."""

    name: str = "reinbot"
    needs_advantages: bool = False

    def weights(self, losses: torch.Tensor, advantages: torch.Tensor | None = None):
        w = uniform_weights(losses)  # ReinboT conditions on returns; it does not reweight
        return w, weight_stats(w)
