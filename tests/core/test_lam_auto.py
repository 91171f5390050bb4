"""lam = auto: lambda from a target ESS fraction (arfm.core.lam_auto), on closed forms."""

import math

import pytest
import torch

from arfm.core.alpha import solve_alpha_from_moments, stationarity_f
from arfm.core.lam_auto import LamCalibrator
from arfm.core.settings import AlphaSolverConfig, auto_constant
from arfm.core.weights import arfm_weights
from arfm.objectives import AdaptiveReinforcedFlowMatching

AUTO = {"lam": "auto", "iters": 40, "tol": 0.0}


def _batches(steps, batch, seed=0, loss_scale=lambda t: 1.0):
    """Gaussian advantages (sigma_R = 1) and squared-Gaussian losses, per step."""
    gen = torch.Generator().manual_seed(seed)
    for t in range(steps):
        adv = torch.randn(batch, generator=gen, dtype=torch.float64)
        losses = loss_scale(t) * torch.randn(batch, generator=gen, dtype=torch.float64).square()
        yield adv, losses


@pytest.mark.parametrize("target", [0.6, 0.8, 0.9])
def test_the_constant_is_the_root_of_f_at_the_target_ess(target):
    x = -math.log(target)
    c = auto_constant(target)
    f = stationarity_f(torch.tensor(x, dtype=torch.float64), torch.tensor(c, dtype=torch.float64))
    assert abs(float(f)) < 1e-12
    # A batch whose statistics equal the running means solves to x = x_e: alpha = sqrt(x_e)/sigma_R.
    sigma_r, sigma_l2 = 1.7, 0.3
    config = AlphaSolverConfig(lam="auto", iters=50, tol=0.0, alpha_max=50.0)
    lam = torch.tensor(c * sigma_l2 / sigma_r, dtype=torch.float64)
    sol = solve_alpha_from_moments(
        torch.tensor(sigma_r**2, dtype=torch.float64),
        torch.tensor(sigma_l2, dtype=torch.float64),
        config,
        lam,
    )
    assert float(sol.alpha) == pytest.approx(math.sqrt(x) / sigma_r, rel=1e-9)


def test_running_means_follow_the_bias_corrected_recursion():
    cal = LamCalibrator(target_ess=0.8, decay=0.9)
    m_l = m_r = w = 0.0
    gen = torch.Generator().manual_seed(3)
    for _ in range(25):
        r, l2 = torch.rand(2, generator=gen, dtype=torch.float64) + 0.1
        lam = cal(r, l2)
        m_l, m_r, w = 0.9 * m_l + 0.1 * float(l2), 0.9 * m_r + 0.1 * float(r), 0.9 * w + 0.1
        assert float(lam) == pytest.approx(auto_constant(0.8) * (m_l / w) / (m_r / w), rel=1e-12)
    # The first step uses that batch alone, whatever the decay.
    fresh = LamCalibrator(0.8, 0.999)
    r, l2 = torch.tensor(0.7, dtype=torch.float64), torch.tensor(0.2, dtype=torch.float64)
    assert float(fresh(r, l2)) == pytest.approx(auto_constant(0.8) * 0.2 / 0.7, rel=1e-12)


def _mean_ess(target, steps, batch, loss_scale=lambda t: 1.0):
    cal = LamCalibrator(target, 0.99)
    ess = []
    for adv, losses in _batches(steps, batch, loss_scale=loss_scale):
        _, stats = arfm_weights(adv, losses, calibrator=cal, target_ess=target, **AUTO)
        assert 0.01 < float(stats["alpha"]) < 5.0  # interior: the target, not a clip, decides
        ess.append(float(stats["ess_frac"]))
    return sum(ess) / len(ess)


@pytest.mark.parametrize("target", [0.6, 0.8, 0.9])
def test_the_mean_ess_over_a_run_is_the_target(target):
    assert _mean_ess(target, 300, 2048) == pytest.approx(target, abs=0.03)


def test_the_target_holds_while_the_loss_scale_falls():
    # The loss scale halves over the run, faster than in training (bench: -30% over 7000 steps);
    # the running means lag about 100 steps behind, which costs ESS (0.78 here), not more.
    halving = lambda t: 2.0 ** (-t / 1000)  # noqa: E731
    assert _mean_ess(0.8, 1000, 512, halving) == pytest.approx(0.8, abs=0.03)


def test_a_fixed_lambda_lets_the_ess_drift_with_the_loss_scale():
    # The counterpart: the paper's fixed lambda calibrated on the first batch drifts.
    batches = list(_batches(2, 2048))
    adv, losses = batches[0]
    cal = LamCalibrator(0.8, 0.0)
    _, first = arfm_weights(adv, losses, calibrator=cal, **AUTO)
    lam = float(first["lam"])
    adv, losses = batches[1]
    _, fixed = arfm_weights(adv, losses / 4, lam=lam, iters=40, tol=0.0)
    _, auto = arfm_weights(adv, losses / 4, calibrator=cal, **AUTO)
    assert float(auto["ess_frac"]) == pytest.approx(0.8, abs=0.03)
    assert float(fixed["ess_frac"]) < 0.6


def test_scaling_every_loss_leaves_auto_unchanged_and_changes_a_fixed_lambda():
    k = 7.3
    a, b = LamCalibrator(0.8, 0.99), LamCalibrator(0.8, 0.99)
    for adv, losses in _batches(40, 64, seed=1):
        wa, sa = arfm_weights(adv, losses, calibrator=a, **AUTO)
        wb, sb = arfm_weights(adv, k * losses, calibrator=b, **AUTO)
        torch.testing.assert_close(sb["alpha"], sa["alpha"], rtol=1e-9, atol=0)
        torch.testing.assert_close(wb, wa, rtol=1e-9, atol=0)
        assert float(sb["lam"]) == pytest.approx(k**2 * float(sa["lam"]), rel=1e-9)
        _, sf = arfm_weights(adv, losses, lam=float(sa["lam"]), iters=40, tol=0.0)
        _, sk = arfm_weights(adv, k * losses, lam=float(sa["lam"]), iters=40, tol=0.0)
        assert float(sk["alpha"]) < 0.5 * float(sf["alpha"])


def test_equal_advantages_give_lambda_zero_and_uniform_weights():
    cal = LamCalibrator(0.8, 0.99)
    w, stats = arfm_weights(torch.zeros(8), torch.rand(8), calibrator=cal, lam="auto")
    assert float(stats["lam"]) == 0.0
    torch.testing.assert_close(w, torch.full((8,), 1 / 8))


def test_state_round_trips_and_a_checkpoint_without_it_starts_afresh():
    cal = LamCalibrator(0.8, 0.99)
    for adv, losses in _batches(5, 32):
        arfm_weights(adv, losses, calibrator=cal, **AUTO)
    copy = LamCalibrator(0.8, 0.99)
    copy.load_state_dict(cal.state_dict())
    assert torch.equal(copy.lam(), cal.lam())
    holder = torch.nn.Module()
    holder.cal = LamCalibrator(0.8, 0.99)
    holder.load_state_dict({}, strict=True)  # a stock checkpoint: no calibration state
    assert float(holder.cal.weight) == 0.0


def test_settings_are_checked_and_auto_needs_its_state():
    AlphaSolverConfig(lam="auto", target_ess=0.5)
    for bad in (
        {"lam": "Auto"},
        {"lam": "auto", "target_ess": 1.0},
        {"lam": "auto", "auto_decay": 1.0},
    ):
        with pytest.raises(ValueError):
            AlphaSolverConfig(**bad)
    with pytest.raises(ValueError, match="LamCalibrator"):
        arfm_weights(torch.randn(4), torch.rand(4), lam="auto")
    objective = AdaptiveReinforcedFlowMatching(AlphaSolverConfig(lam="auto", target_ess=0.7))
    assert isinstance(objective.state, LamCalibrator) and objective.state.target_ess == 0.7
    assert AdaptiveReinforcedFlowMatching().state is None


def test_auto_weights_compile_without_graph_breaks():
    # A graph break (an .item(), a data-dependent branch) would fail fullgraph: no host sync.
    adv, losses = torch.randn(16), torch.rand(16)
    eager, compiled_cal = LamCalibrator(0.8, 0.9), LamCalibrator(0.8, 0.9)
    torch._dynamo.reset()
    compiled = torch.compile(arfm_weights, fullgraph=True, backend="eager")
    for s in range(3):
        w_c, s_c = compiled(
            adv * (1 + s), losses, lam="auto", calibrator=compiled_cal, check_finite=False
        )
        w_e, s_e = arfm_weights(
            adv * (1 + s), losses, lam="auto", calibrator=eager, check_finite=False
        )
        torch.testing.assert_close(w_c, w_e)
        torch.testing.assert_close(s_c["lam"], s_e["lam"])
    torch.testing.assert_close(compiled_cal.weight, eager.weight)


@pytest.mark.gpu
def test_auto_weights_do_not_synchronise_with_the_host():
    adv, losses = torch.randn(64, device="cuda"), torch.rand(64, device="cuda")
    cal = LamCalibrator().cuda()
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        for _ in range(3):
            w, stats = arfm_weights(adv, losses, lam="auto", calibrator=cal, check_finite=False)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert w.device.type == "cuda" and stats["lam"].device.type == "cuda"
