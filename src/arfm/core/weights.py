"""Per-sample weights of the training objectives (docs/algorithm.md). All weights are constants for the
gradient and are normalised over the *global* batch: under torch.distributed they sum to 1 over
all processes together (use :func:`arfm.core.reduce.weighted_loss`, which accounts for the
gradient averaging of data parallelism).

    fm    (pi0)   w_i = 1 / B
    rwr           w_i = softmax_i(R_i / beta)          = fixed alpha = 1 / beta
    arfm          w_i = softmax_i(alpha* R_i)          alpha* from Algorithm 1 (arfm.core.alpha)

Shapes: advantages R [B], losses L [B], weights [B].
"""

from __future__ import annotations

import torch

from arfm.core import _dist
from arfm.core.alpha import (
    AlphaSolverConfig,
    check_batch,
    compute_dtype,
    solve_alpha_full,
)
from arfm.core.lam_auto import LamCalibrator


def uniform_weights(losses: torch.Tensor) -> torch.Tensor:
    """w_i = 1 / B_global for a batch of per-sample losses [B] (flow matching, pi0)."""
    if losses.dim() != 1 or losses.numel() == 0:
        raise ValueError(f"losses must have shape [B] with B >= 1, got {tuple(losses.shape)}")
    dtype = compute_dtype(losses)
    n = _dist.global_count(losses, dtype)
    return torch.ones(losses.shape, dtype=dtype, device=losses.device) / n


def softmax_weights(logits: torch.Tensor) -> torch.Tensor:
    """softmax over the global batch: exp(z_i - max z) / sum_j exp(z_j - max z), detached."""
    z = logits.detach().to(compute_dtype(logits))
    m = _dist.global_max(z.max())
    e = torch.exp(z - m)
    return e / _dist.global_sum(e.sum())


def fixed_alpha_weights(
    advantages: torch.Tensor, alpha: float | torch.Tensor, *, check_finite: bool = True
) -> torch.Tensor:
    """w_i = softmax_i(alpha R_i) with a fixed alpha; RWR with temperature beta is alpha = 1/beta."""
    check_batch(check_finite=check_finite, advantages=advantages)
    alpha = torch.as_tensor(alpha, dtype=compute_dtype(advantages))  # not float32 for float64 R
    if alpha.dim() != 0:
        raise ValueError(f"alpha must be a scalar, got shape {tuple(alpha.shape)}")
    if not torch.compiler.is_compiling() and not bool(alpha >= 0):
        raise ValueError(f"alpha must be >= 0, got {float(alpha)}")
    return softmax_weights(alpha.to(advantages.device) * advantages.detach())


def weight_stats(weights: torch.Tensor) -> dict[str, torch.Tensor]:
    """Effective sample size as a fraction of B (1 / sum w^2 / B) and the largest weight, global."""
    n = _dist.global_count(weights, weights.dtype)
    sum_sq = _dist.global_sum(weights.square().sum())
    return {
        "ess_frac": 1.0 / (sum_sq * n),
        "max_weight": _dist.global_max(weights.max()),
    }


def arfm_weights(
    advantages: torch.Tensor,
    losses: torch.Tensor,
    *,
    paper_exp_energy: bool = False,
    check_finite: bool = True,
    calibrator: LamCalibrator | None = None,
    **solver_kwargs,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """ARFM weights w_i = softmax_i(alpha* R_i) and their diagnostics (docs/algorithm.md).

    ``losses`` are the per-sample flow-matching losses of this batch (detached here: alpha* and
    the weights are constants for the gradient). ``solver_kwargs`` are the fields of
    :class:`AlphaSolverConfig` (lam, alpha_min, alpha_max, iters, tol, paper_literal_range).
    ``paper_exp_energy`` uses the logits alpha* exp(R_i) of the paper's Algorithm 2 as printed.
    With ``lam="auto"``, ``calibrator`` holds the running statistics that set lambda
    (:mod:`arfm.core.lam_auto`); this batch updates them before it is weighted.

    Returns weights [B] and 0-dim tensors: alpha, lam, sigma_r, sigma_l2, signal (= alpha*
    sigma_R = sqrt(x*)), ess_frac, max_weight, iterations. Nothing is read back to the host (with
    ``check_finite=False``), so logging decides when to pay for a sync.
    """
    config = AlphaSolverConfig(**solver_kwargs)
    solution = solve_alpha_full(
        advantages, losses, config, check_finite=check_finite, calibrator=calibrator
    )
    r = advantages.detach().to(solution.alpha.dtype)
    energy = torch.exp(r) if paper_exp_energy else r
    weights = softmax_weights(solution.alpha * energy)
    stats = {
        "alpha": solution.alpha,
        "lam": solution.lam,
        "sigma_r": solution.sigma_r,
        "sigma_l2": solution.sigma_l2,
        "signal": solution.alpha * solution.sigma_r,
        "iterations": solution.iterations,
        **weight_stats(weights),
    }
    return weights, stats
