"""The four objectives on closed forms: what weights each gives, and reinbot's expectile term."""

import math

import numpy as np
import pytest
import torch

from arfm.core.alpha import objective_j
from arfm.core.settings import AlphaSolverConfig
from arfm.objectives import (
    AdaptiveReinforcedFlowMatching,
    FlowMatching,
    ReinboTFlowMatching,
    RewardWeightedRegression,
)
from arfm.objectives.reinbot import expectile_loss

GEN = torch.Generator().manual_seed(5)
LOSSES = torch.rand(12, generator=GEN, dtype=torch.float64) * 2
ADV = torch.randn(12, generator=GEN, dtype=torch.float64)


def softmax_loop(logits):
    """exp(z_i) / sum_j exp(z_j), one term at a time in Python floats."""
    z = [float(v) for v in logits]
    top = max(z)
    e = [math.exp(v - top) for v in z]
    return [v / sum(e) for v in e]


@pytest.mark.parametrize("objective", [FlowMatching(), ReinboTFlowMatching()])
def test_fm_and_reinbot_weigh_every_sample_alike(objective):
    w, stats = objective.weights(LOSSES, ADV)
    assert torch.equal(w, torch.full((12,), 1 / 12, dtype=w.dtype))
    assert float(stats["ess_frac"]) == pytest.approx(1.0)
    assert not w.requires_grad


@pytest.mark.parametrize("beta", [0.5, 1.0, 3.0])
def test_rwr_is_the_softmax_of_advantage_over_beta(beta):
    w, stats = RewardWeightedRegression(beta=beta).weights(LOSSES, ADV)
    assert w.tolist() == pytest.approx(softmax_loop(ADV / beta), rel=1e-12)
    assert float(stats["alpha"]) == pytest.approx(1 / beta)
    ess = 1 / sum(v * v for v in softmax_loop(ADV / beta)) / 12
    assert float(stats["ess_frac"]) == pytest.approx(ess, rel=1e-12)
    with pytest.raises(ValueError, match="beta must be > 0"):
        RewardWeightedRegression(beta=0.0)
    with pytest.raises(ValueError, match="needs advantages"):
        RewardWeightedRegression().weights(LOSSES, None)


@pytest.mark.parametrize("lam", [5e-3, 5e-2, 0.5])
def test_arfm_weights_are_the_softmax_at_the_minimiser_of_j(lam):
    objective = AdaptiveReinforcedFlowMatching(AlphaSolverConfig(lam=lam, iters=60, tol=0.0))
    w, stats = objective.weights(LOSSES, ADV)
    sigma_r = float(ADV.square().mean().sqrt())
    sigma_l2 = float(LOSSES.var(unbiased=False))
    grid = np.linspace(0.01, 5.0, 200_001)
    j = objective_j(torch.from_numpy(grid), sigma_r, sigma_l2, lam).numpy()
    alpha = float(grid[int(np.argmin(j))])
    assert float(stats["alpha"]) == pytest.approx(alpha, abs=5e-5)
    assert w.tolist() == pytest.approx(softmax_loop(float(stats["alpha"]) * ADV), rel=1e-10)


def test_arfm_with_the_printed_exp_energy_and_with_equal_advantages():
    config = AlphaSolverConfig(lam=5e-2)
    w, stats = AdaptiveReinforcedFlowMatching(config, paper_exp_energy=True).weights(LOSSES, ADV)
    assert w.tolist() == pytest.approx(softmax_loop(float(stats["alpha"]) * ADV.exp()), rel=1e-10)
    w, stats = AdaptiveReinforcedFlowMatching(config).weights(LOSSES, torch.zeros(12))
    assert torch.allclose(w, torch.full((12,), 1 / 12, dtype=w.dtype))
    assert float(stats["alpha"]) == pytest.approx(0.01)  # alpha_min: no signal
    with pytest.raises(ValueError, match="needs advantages"):
        AdaptiveReinforcedFlowMatching().weights(LOSSES, None)


def test_expectile_loss_is_half_the_squared_error_at_one_half_and_asymmetric_otherwise():
    pred, target = torch.tensor([0.0, 1.0, 2.0]), torch.tensor([1.0, 1.0, 0.0])
    assert expectile_loss(pred, target, 0.5).tolist() == pytest.approx([0.5, 0.0, 2.0])
    # m = 0.9: an under-prediction (u > 0) costs m u^2, an over-prediction (1 - m) u^2.
    assert expectile_loss(pred, target, 0.9).tolist() == pytest.approx([0.9, 0.0, 0.4])


@pytest.mark.parametrize("m", [0.5, 0.7, 0.9])
def test_the_minimiser_of_the_expectile_loss_is_the_m_expectile(m):
    y = torch.randn(400, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    # The m-expectile e solves m E[(y - e)+] = (1 - m) E[(e - y)+] (bisection, increasing in e).
    lo, hi = float(y.min()), float(y.max())
    for _ in range(200):
        e = 0.5 * (lo + hi)
        gap = m * (y - e).clamp_min(0).mean() - (1 - m) * (e - y).clamp_min(0).mean()
        lo, hi = (e, hi) if gap > 0 else (lo, e)
    grid = torch.linspace(lo - 0.5, lo + 0.5, 20_001, dtype=torch.float64)
    risk = torch.stack([expectile_loss(torch.full_like(y, g), y, m).mean() for g in grid[::20]])
    assert float(grid[::20][int(risk.argmin())]) == pytest.approx(lo, abs=1.1e-3)
    if m == 0.5:
        assert lo == pytest.approx(float(y.mean()), abs=1e-9)  # the mean
    else:
        assert lo > float(y.mean())  # a high return the data still supports
