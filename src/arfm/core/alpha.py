"""The adaptive scaling factor alpha* of ARFM (paper Algorithm 1, Corollaries 1-2; docs/algorithm.md).

Under the paper's Assumptions 1-3 (advantages ~ N(0, sigma_R^2), per-sample losses with variance
sigma_L^2), the trade-off between the RL signal and the gradient variance is

    J(alpha) = sigma_L^2 (e^{2 alpha^2 sigma_R^2} - e^{alpha^2 sigma_R^2}) - lam alpha sigma_R^2,

(Corollary 1), convex for alpha > 0. With x = alpha^2 sigma_R^2 its stationarity condition is

    F(x) = 4 sqrt(x) e^{2x} - 2 sqrt(x) e^{x} - lam sigma_R / sigma_L^2 = 0,   alpha* = sqrt(x*)/sigma_R

(Corollary 2). F is increasing for x > 0, so bisection finds the unique root; the minimiser of J
over [alpha_min, alpha_max] is that root clipped to the interval.

Decisions (docs/algorithm.md): bisection runs on x in [alpha_min^2 sigma_R^2, alpha_max^2 sigma_R^2] (the
paper prints [sigma^2 alpha_min, sigma^2 alpha_max], kept as ``paper_literal_range``); when F > 0
(< 0) on the whole range the answer is alpha_min (alpha_max); sigma_R = 0 gives alpha_min (the
weights are uniform whatever alpha), sigma_L = 0 with sigma_R > 0 gives alpha_max (J is then
-lam alpha sigma_R^2). The loop has a fixed length and uses ``torch.where``: no ``.item()``, no
data-dependent Python branch, no host-device synchronisation, so it compiles into a training step.

Accuracy: M bisection steps leave x within (x_high - x_low) / 2^M, i.e. alpha within about
alpha_max^2 / (2^{M+1} alpha) absolute; with the defaults (M = 20) that is 1.2e-5 / alpha, so a
relative error below 1e-3 for alpha* >= 0.11 and coarser below. The ablation over M measures
whether that matters.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from arfm.core import _dist
from arfm.core.settings import LAM_AUTO, AlphaSolverConfig


class AlphaSolution(NamedTuple):
    """alpha* and the batch statistics it was computed from (all 0-dim tensors)."""

    alpha: torch.Tensor
    sigma_r: torch.Tensor
    sigma_l2: torch.Tensor
    iterations: torch.Tensor
    lam: torch.Tensor
    """The lambda used: the configured one, or lam auto's calibrated value."""


def compute_dtype(*tensors: torch.Tensor) -> torch.dtype:
    """At least float32 for statistics (bf16/fp16 losses are upcast); float64 stays float64."""
    dtype = torch.float32
    for t in tensors:
        dtype = torch.promote_types(dtype, t.dtype)
    return dtype


def check_batch(*, check_finite: bool, **named: torch.Tensor) -> None:
    """Raise ValueError naming the argument when per-sample tensors [B] cannot be weighted."""
    for name, t in named.items():
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.dim() != 1:
            raise ValueError(f"{name} must have shape [B], got {tuple(t.shape)}")
        if t.numel() == 0:
            raise ValueError(f"{name} is empty: a batch needs at least one sample")
        if not t.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got {t.dtype}")
    shapes = {name: tuple(t.shape) for name, t in named.items()}
    if len(set(shapes.values())) > 1:
        raise ValueError(f"per-sample inputs must share one shape [B], got {shapes}")
    if check_finite and not torch.compiler.is_compiling():
        for name, t in named.items():
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"{name} contains NaN or inf")


def batch_moments(
    advantages: torch.Tensor, losses: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """sigma_R^2 = mean(R^2) and sigma_L^2 = population variance of L, over the global batch.

    R* is zero-mean by construction (leave-one-out centring), hence mean(R^2) and not var(R).
    """
    dtype = compute_dtype(advantages, losses)
    r = advantages.detach().to(dtype)
    loss = losses.detach().to(dtype)
    n = _dist.global_count(loss, dtype)
    sums = _dist.global_sum(torch.stack([r.square().sum(), loss.sum()]))
    sigma_r2 = sums[0] / n
    mean_l = sums[1] / n
    sigma_l2 = _dist.global_sum((loss - mean_l).square().sum()) / n
    # Equal losses leave a variance of rounding noise (the mean is rounded): call it zero.
    noise_floor = (8 * torch.finfo(dtype).eps * mean_l.abs()).square()
    sigma_l2 = torch.where(sigma_l2 <= noise_floor, torch.zeros_like(sigma_l2), sigma_l2)
    return sigma_r2, sigma_l2


def stationarity_f(x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """F(x) = 4 sqrt(x) e^{2x} - 2 sqrt(x) e^x - c, written as 2 sqrt(x) e^x (2 e^x - 1) - c.

    The factored form overflows to +inf (never inf - inf = NaN) for large x.
    """
    ex = torch.exp(x)
    return 2 * torch.sqrt(x) * ex * (2 * ex - 1) - c


def objective_j(alpha, sigma_r, sigma_l2, lam) -> torch.Tensor:
    """J(alpha) = sigma_L^2 (e^{2 alpha^2 sigma_R^2} - e^{alpha^2 sigma_R^2}) - lam alpha sigma_R^2.

    Corollary 1. Broadcasts over tensor arguments; e^{2x} - e^x is computed as e^x expm1(x) to
    keep its precision for small x.
    """
    args = (alpha, sigma_r, sigma_l2, lam)
    tensors = [a for a in args if isinstance(a, torch.Tensor)]
    dtype = compute_dtype(*tensors) if tensors else torch.float64
    alpha, sigma_r, sigma_l2, lam = (torch.as_tensor(a, dtype=dtype) for a in args)
    x = alpha.square() * sigma_r.square()
    return sigma_l2 * torch.exp(x) * torch.expm1(x) - lam * alpha * sigma_r.square()


#: Bisection levels evaluated together: one round evaluates 2^k - 1 points at once.
BLOCK_LEVELS = 10


def bisect(
    lo: torch.Tensor, hi: torch.Tensor, c: torch.Tensor, tol: float, iters: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``iters`` steps of Algorithm 1's bisection on F(x) = 0, returning (x_low, x_high, steps).

    Exactly the printed loop — x_mid = (x_low + x_high) / 2; stop if |F(x_mid)| < tol; move
    x_high (F > 0) or x_low (F <= 0) to x_mid — but k <= BLOCK_LEVELS levels at a time: the k
    levels of a round can only visit the 2^k - 1 dyadic points of the bracket, so F is
    evaluated on all of them in one vectorised call. F increasing makes the number q of points
    with F <= 0 the index of the cell the k steps end in, and the points the loop visits on
    its way there are the k midpoints p_l = (q // 2^(k-l+1)) 2^(k-l+1) + 2^(k-l). The first of
    them with |F| < tol is where the loop would have stopped: the bracket collapses onto it,
    so later rounds leave it there. ``steps`` counts the loop iterations run (<= iters).

    About 30 tensor operations per 10 iterations instead of 200: eager mode is dominated by
    per-operation dispatch on 0-dim tensors, not by arithmetic.
    """
    dev, dtype = lo.device, lo.dtype
    steps = torch.zeros((), dtype=torch.int64, device=dev)
    stopped = torch.zeros((), dtype=torch.bool, device=dev)
    remaining = iters
    while remaining > 0:  # static: the round sizes depend on ``iters`` only
        k = min(BLOCK_LEVELS, remaining)
        remaining -= k
        cells = 2**k
        frac = torch.arange(1, cells, device=dev, dtype=dtype) / cells  # [2^k - 1]
        width = hi - lo
        xs = lo + width * frac
        f = stationarity_f(xs, c)
        q = (f <= 0).sum()  # the cell [q, q + 1] of 2^k that k steps end in
        span = 2 ** torch.arange(k, 0, -1, device=dev)  # 2^(k-l+1) for l = 1..k
        path = torch.div(q, span, rounding_mode="floor") * span + span // 2  # p_l in 1..2^k-1
        hits = f.gather(0, path - 1).abs() < tol  # [k], in the order the loop visits them
        any_hit = hits.any()
        first = torch.argmax(hits.to(torch.int64)).reshape(1)  # first visited with |F| < tol
        x_hit = xs.gather(0, path.gather(0, first) - 1).reshape(())
        new_lo = lo + width * (q.to(dtype) / cells)
        new_hi = lo + width * ((q + 1).to(dtype) / cells)
        lo = torch.where(any_hit, x_hit, new_lo)
        hi = torch.where(any_hit, x_hit, new_hi)
        steps = steps + torch.where(stopped, 0, torch.where(any_hit, first[0] + 1, k))
        stopped = stopped | any_hit
    return lo, hi, steps


def solve_alpha_from_moments(
    sigma_r2: torch.Tensor,
    sigma_l2: torch.Tensor,
    config: AlphaSolverConfig,
    lam: torch.Tensor | None = None,
) -> AlphaSolution:
    """Algorithm 1 on precomputed batch moments (0-dim tensors). See the module docstring.

    ``lam`` (a 0-dim tensor) replaces ``config.lam``; with ``lam = auto`` it is required (the
    calibrated value, :class:`arfm.core.lam_auto.LamCalibrator`).
    """
    if lam is None:
        if config.lam == LAM_AUTO:
            raise ValueError("lam auto needs the calibrated lambda (arfm.core.lam_auto)")
        lam = config.lam
    else:
        lam = lam.to(sigma_r2.dtype)
    sigma_r = torch.sqrt(sigma_r2)
    has_signal = sigma_r2 > 0
    has_variance = sigma_l2 > 0
    # Safe denominators: the branches that would divide by zero are replaced at the end.
    c = lam * sigma_r / torch.where(has_variance, sigma_l2, 1.0)
    a_lo, a_hi = config.alpha_min, config.alpha_max
    if not config.paper_literal_range:
        a_lo, a_hi = a_lo**2, a_hi**2
    ends = sigma_r2 * torch.tensor([a_lo, a_hi], dtype=sigma_r2.dtype, device=sigma_r2.device)

    lo, hi, iterations = bisect(ends[0], ends[1], c, config.tol, config.iters)

    alpha = torch.sqrt((lo + hi) * 0.5) / torch.where(has_signal, sigma_r, 1.0)
    alpha = alpha.clamp(config.alpha_min, config.alpha_max)
    if not config.paper_literal_range:
        # F increasing: a sign that holds at both ends of the range decides the end.
        f_ends = stationarity_f(ends, c)
        alpha = torch.where(f_ends[0] >= 0, config.alpha_min, alpha)
        alpha = torch.where(f_ends[1] <= 0, config.alpha_max, alpha)
    alpha = torch.where(has_variance, alpha, config.alpha_max)
    alpha = torch.where(has_signal, alpha, config.alpha_min)
    lam = lam.to(alpha) if isinstance(lam, torch.Tensor) else torch.full_like(alpha, lam)
    return AlphaSolution(alpha, sigma_r, sigma_l2, iterations, lam)


def solve_alpha_full(
    advantages: torch.Tensor,
    losses: torch.Tensor,
    config: AlphaSolverConfig | None = None,
    *,
    check_finite: bool = True,
    calibrator=None,
) -> AlphaSolution:
    """alpha* with the statistics behind it, for per-sample advantages and losses of shape [B].

    With ``lam="auto"``, ``calibrator`` (a :class:`arfm.core.lam_auto.LamCalibrator`) holds the
    running statistics that set lambda; this batch updates them before alpha* is solved.
    """
    config = config or AlphaSolverConfig()
    check_batch(check_finite=check_finite, advantages=advantages, losses=losses)
    sigma_r2, sigma_l2 = batch_moments(advantages, losses)
    lam = None
    if config.lam == LAM_AUTO:
        if calibrator is None:
            raise ValueError(
                "lam='auto' needs a LamCalibrator (arfm.core.lam_auto) to hold its state"
            )
        lam = calibrator(torch.sqrt(sigma_r2), sigma_l2)
    return solve_alpha_from_moments(sigma_r2, sigma_l2, config, lam)


def solve_alpha(
    advantages: torch.Tensor,
    losses: torch.Tensor,
    lam: float = AlphaSolverConfig.lam,
    alpha_min: float = AlphaSolverConfig.alpha_min,
    alpha_max: float = AlphaSolverConfig.alpha_max,
    iters: int = AlphaSolverConfig.iters,
    tol: float = AlphaSolverConfig.tol,
    paper_literal_range: bool = AlphaSolverConfig.paper_literal_range,
    *,
    check_finite: bool = True,
) -> torch.Tensor:
    """alpha* for advantages R [B] and detached per-sample losses L [B]; 0-dim, same device.

    ``check_finite`` rejects NaN/inf inputs with a ValueError; it is the one check that reads a
    value back to the host, and it is skipped inside ``torch.compile`` and when set to False.
    """
    config = AlphaSolverConfig(lam, alpha_min, alpha_max, iters, tol, paper_literal_range)
    return solve_alpha_full(advantages, losses, config, check_finite=check_finite).alpha
