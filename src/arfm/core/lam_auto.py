"""``lam = auto``: ARFM's lambda set from a target effective sample size instead of by hand.

lambda converts advantage units into squared-loss units: Algorithm 1 solves F(x) = c with
x = alpha^2 sigma_R^2 and c = lam sigma_R / sigma_L^2 (:mod:`arfm.core.alpha`), so the same
lambda means a different weighting wherever the loss scale differs (normalisation, chunk length,
training stage). Under the paper's Gaussian assumption on the advantages the ESS fraction of
softmax(alpha R) is

    ESS / B = E[e^{alpha R}]^2 / E[e^{2 alpha R}] = e^{-alpha^2 sigma_R^2} = e^{-x},

so a target ESS fraction e fixes x_e = -ln e and, through F, the constant

    c_e = F(x_e) = 4 sqrt(x_e) e^{2 x_e} - 2 sqrt(x_e) e^{x_e}.

``lam = auto`` sets lambda_t = c_e * mean(sigma_L^2) / mean(sigma_R) from running means of the
batch statistics and then solves alpha* per batch exactly as with a fixed lambda. A batch with
average statistics gets x = x_e, the target ESS; a batch whose losses vary more gets less RL
signal (c falls with sigma_L^2), as the paper argues. Only the overall scale is set, by a
unit-free number: multiplying every loss by k multiplies lambda by k^2 and leaves alpha*,
the weights and the training unchanged.

The running means are exponential moving averages with Adam's bias correction,

    m_t = d m_{t-1} + (1 - d) v_t,   w_t = d w_{t-1} + (1 - d),   mean_t = m_t / w_t,

updated with the current batch before it is weighted: the first batch uses its own statistics
(x = x_e exactly, no warm-up window with a guessed lambda), later batches average over about
1 / (1 - d) steps (d = 0.99: 100), which smooths the batch-to-batch noise of sigma_L^2 that the
per-batch adaptivity responds to, yet follows the fall of the loss scale over a run. A window
frozen after a warm-up would keep the paper's drift instead (alpha* growing as the losses
shrink) and with it a dataset-dependent ESS late in the run, which is what ``auto`` removes.

Everything stays on the device (no ``.item()``): the calibration adds no host synchronisation.
The batch statistics are the global ones (:func:`arfm.core.alpha.batch_moments`), so every
process holds the same state. The state is a module with float64 buffers, checkpointed with the
run, so that a resumed run is bit-identical.
"""

from __future__ import annotations

import torch

from arfm.core.settings import AlphaSolverConfig, auto_constant


class LamCalibrator(torch.nn.Module):
    """Running means of sigma_L^2 and sigma_R and the lambda they give (see the module docstring).

    ``forward(sigma_r, sigma_l2)`` updates the means with one batch's statistics (0-dim tensors)
    and returns lambda_t as a 0-dim float64 tensor on their device.
    """

    def __init__(
        self,
        target_ess: float = AlphaSolverConfig.target_ess,
        decay: float = AlphaSolverConfig.auto_decay,
    ) -> None:
        super().__init__()
        if not 0 <= decay < 1:
            raise ValueError(f"the decay of lam auto must be in [0, 1), got {decay}")
        self.target_ess = float(target_ess)
        self.decay = float(decay)
        self.constant = auto_constant(target_ess)
        zero = torch.zeros((), dtype=torch.float64)
        self.register_buffer("sum_l2", zero.clone())
        self.register_buffer("sum_r", zero.clone())
        self.register_buffer("weight", zero.clone())

    def forward(self, sigma_r: torch.Tensor, sigma_l2: torch.Tensor) -> torch.Tensor:
        d = self.decay
        with torch.no_grad():
            self.sum_l2.mul_(d).add_((1 - d) * sigma_l2.detach().to(torch.float64))
            self.sum_r.mul_(d).add_((1 - d) * sigma_r.detach().to(torch.float64))
            self.weight.mul_(d).add_(1 - d)
        return self.lam()

    def lam(self) -> torch.Tensor:
        """lambda from the current means; 0 while the mean sigma_R is 0 (alpha is alpha_min then
        whatever lambda is: equal advantages give uniform weights)."""
        mean_r = self.sum_r / self.weight.clamp_min(1e-300)
        mean_l2 = self.sum_l2 / self.weight.clamp_min(1e-300)
        safe_r = torch.where(mean_r > 0, mean_r, torch.ones_like(mean_r))
        return torch.where(mean_r > 0, self.constant * mean_l2 / safe_r, torch.zeros_like(mean_r))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A checkpoint written before this state existed (a stock pretrained LeRobot policy) has
        # none: the calibration starts afresh instead of failing a strict load.
        for name, buffer in self._buffers.items():
            state_dict.setdefault(prefix + name, buffer.detach().clone())
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def extra_repr(self) -> str:
        return f"target_ess={self.target_ess}, decay={self.decay}"
