import itertools
import math

import numpy as np
import pytest
import torch

from arfm.core.alpha import objective_j, solve_alpha, stationarity_f
from arfm.core.settings import AlphaSolverConfig

ALPHA_MIN, ALPHA_MAX = 0.01, 5.0


def batch_with_moments(sigma_r, sigma_l2, b=16):
    """Advantages with mean(R^2) = sigma_r^2 and losses with population variance sigma_l2."""
    signs = torch.tensor([1.0, -1.0] * (b // 2), dtype=torch.float64)
    return sigma_r * signs, 0.5 + math.sqrt(sigma_l2) * signs


def j_numpy(alpha, sigma_r, sigma_l2, lam):
    x = alpha**2 * sigma_r**2
    return sigma_l2 * np.exp(x) * np.expm1(x) - lam * alpha * sigma_r**2


def brute_force_alpha(sigma_r, sigma_l2, lam, n=200_001):
    """argmin of J on a dense geometric grid over [alpha_min, alpha_max], refined by ternary
    search between the grid neighbours (J is convex for alpha > 0)."""
    grid = np.geomspace(ALPHA_MIN, ALPHA_MAX, n)
    k = int(np.argmin(j_numpy(grid, sigma_r, sigma_l2, lam)))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, n - 1)]
    for _ in range(200):
        a, b = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        if j_numpy(a, sigma_r, sigma_l2, lam) < j_numpy(b, sigma_r, sigma_l2, lam):
            hi = b
        else:
            lo = a
    return 0.5 * (lo + hi)


CASES = list(
    itertools.product(
        [0.05, 0.3, 1.0, 2.0],  # sigma_R
        [1e-6, 1e-4, 1e-2, 1.0],  # sigma_L^2
        [5e-5, 5e-4, 5e-2, 5.0],  # lambda
    )
)


def _regime(ref):
    if ref <= ALPHA_MIN * (1 + 1e-6):
        return "min"
    if ref >= ALPHA_MAX * (1 - 1e-6):
        return "max"
    return "interior"


def test_the_cases_cover_both_clipping_regimes_and_the_interior():
    regimes = {_regime(brute_force_alpha(*case)) for case in CASES}
    assert regimes == {"min", "max", "interior"}


@pytest.mark.parametrize(("sigma_r", "sigma_l2", "lam"), CASES)
def test_solve_alpha_minimises_j(sigma_r, sigma_l2, lam):
    # Enough iterations and no early stop: the bisection itself must land on the minimiser.
    ref = brute_force_alpha(sigma_r, sigma_l2, lam)
    adv, losses = batch_with_moments(sigma_r, sigma_l2)
    alpha = float(solve_alpha(adv, losses, lam=lam, iters=60, tol=0.0))
    regime = _regime(ref)
    if regime == "interior":
        assert abs(alpha - ref) / ref < 1e-3
    else:
        assert alpha == (ALPHA_MIN if regime == "min" else ALPHA_MAX)


@pytest.mark.parametrize(("sigma_r", "sigma_l2", "lam"), CASES)
def test_default_settings_reach_the_documented_accuracy(sigma_r, sigma_l2, lam):
    # M = 20 steps on [alpha_min^2, alpha_max^2] sigma_R^2 pin x to (alpha_max^2 sigma_R^2) / 2^20;
    # the tolerance |F| < 1e-5 moves x by at most 1e-5 / F'(x) <= 1e-5 sqrt(x). Together they
    # bound the error in alpha = sqrt(x) / sigma_R (module docstring of arfm.core.alpha).
    ref = brute_force_alpha(sigma_r, sigma_l2, lam)
    adv, losses = batch_with_moments(sigma_r, sigma_l2)
    alpha = float(solve_alpha(adv, losses, lam=lam))
    x_ref = (ref * sigma_r) ** 2
    dx = ALPHA_MAX**2 * sigma_r**2 / 2**20 + 1e-5 * math.sqrt(x_ref)
    bound = dx / (2 * math.sqrt(x_ref) * sigma_r) if _regime(ref) == "interior" else 0.0
    assert abs(alpha - ref) <= bound * 1.01 + 1e-12 * ref
    if _regime(ref) == "interior" and ref >= 0.15:
        assert abs(alpha - ref) / ref < 1e-3


def test_small_lambda_limit_matches_the_closed_form():
    # For small c = lam sigma_R / sigma_L^2, alpha* ~= lam / (2 sigma_L^2) (docs/algorithm.md).
    adv, losses = batch_with_moments(1.0, 1e-3)
    alpha = float(solve_alpha(adv, losses, lam=1e-5, alpha_min=1e-4, iters=60, tol=0.0))
    # Next term: sqrt(x) ~= c/2 (1 - 1.5 x), x = 2.5e-5 here.
    assert alpha == pytest.approx(1e-5 / (2 * 1e-3), rel=1e-4)


def paper_algorithm_1(adv, losses, lam, alpha_min, alpha_max, m, eps):
    """Algorithm 1 exactly as printed (x_low = sigma^2 alpha_min), in Python floats."""
    b = len(adv)
    sigma_r2 = sum(r * r for r in adv) / b
    mu = sum(losses) / b
    sigma_l2 = sum((v - mu) ** 2 for v in losses) / b
    sigma_r = math.sqrt(sigma_r2)
    x_low, x_high = sigma_r2 * alpha_min, sigma_r2 * alpha_max

    def f(x):
        return (
            4 * math.sqrt(x) * math.exp(2 * x)
            - 2 * math.sqrt(x) * math.exp(x)
            - lam * sigma_r / sigma_l2
        )

    for _ in range(m):
        x_mid = 0.5 * (x_low + x_high)
        if abs(f(x_mid)) < eps:
            break
        if f(x_mid) > 0:
            x_high = x_mid
        else:
            x_low = x_mid
    alpha = math.sqrt(0.5 * (x_low + x_high)) / sigma_r
    return min(max(alpha, alpha_min), alpha_max)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("lam", [5e-4, 5e-2, 5.0])
def test_literal_range_reproduces_the_printed_algorithm(seed, lam):
    gen = torch.Generator().manual_seed(seed)
    adv = torch.randn(16, generator=gen, dtype=torch.float64)
    losses = torch.rand(16, generator=gen, dtype=torch.float64) * 0.1
    for m, eps in [(20, 1e-5), (5, 1e-5), (20, 0.0), (1, 1e-5)]:
        ours = float(solve_alpha(adv, losses, lam=lam, iters=m, tol=eps, paper_literal_range=True))
        printed = paper_algorithm_1(
            adv.tolist(), losses.tolist(), lam, ALPHA_MIN, ALPHA_MAX, m, eps
        )
        assert ours == pytest.approx(printed, rel=1e-9)


def test_literal_and_consistent_ranges_differ_where_the_paper_is_inconsistent():
    # With sigma_R = 1 both ranges are [alpha_min, alpha_max] vs [alpha_min^2, alpha_max^2] in x:
    # a minimiser above sqrt(alpha_max) = 2.24 is out of the literal bracket.
    adv, losses = batch_with_moments(1.0, 1e-6)
    consistent = float(solve_alpha(adv, losses, lam=5.0))
    literal = float(solve_alpha(adv, losses, lam=5.0, paper_literal_range=True))
    assert consistent > 2.3 and literal <= math.sqrt(ALPHA_MAX) + 1e-6


def test_solver_stops_early_and_reports_its_iterations():
    from arfm.core.alpha import solve_alpha_full

    adv, losses = batch_with_moments(1.0, 1e-2)
    loose = solve_alpha_full(adv, losses, AlphaSolverConfig(lam=5e-2, tol=1e-1))
    exact = solve_alpha_full(adv, losses, AlphaSolverConfig(lam=5e-2, tol=0.0))
    assert 1 <= int(loose.iterations) < 20
    assert int(exact.iterations) == 20
    # At the stopping point F is within the tolerance.
    x = (loose.alpha * loose.sigma_r) ** 2
    c = 5e-2 * loose.sigma_r / loose.sigma_l2
    assert abs(float(stationarity_f(x, c))) < 1e-1


def test_objective_j_matches_corollary_1_and_its_derivative_vanishes_at_alpha_star():
    sigma_r, sigma_l2, lam = 0.8, 1e-2, 5e-2
    alpha = torch.tensor(0.7, dtype=torch.float64)
    x = (0.7 * 0.8) ** 2
    expected = sigma_l2 * (math.exp(2 * x) - math.exp(x)) - lam * 0.7 * sigma_r**2
    assert float(objective_j(alpha, sigma_r, sigma_l2, lam)) == pytest.approx(expected, rel=1e-12)
    adv, losses = batch_with_moments(sigma_r, sigma_l2)
    a_star = solve_alpha(adv, losses, lam=lam, iters=60, tol=0.0).clone().requires_grad_(True)
    objective_j(a_star, torch.tensor(sigma_r, dtype=torch.float64), sigma_l2, lam).backward()
    assert abs(float(a_star.grad)) < 1e-9


def test_degenerate_batches_are_defined():
    adv_equal = torch.zeros(8)
    losses = torch.rand(8)
    lowest, highest = torch.tensor(ALPHA_MIN), torch.tensor(ALPHA_MAX)
    assert solve_alpha(adv_equal, losses) == lowest
    adv = torch.randn(8)
    assert solve_alpha(adv, torch.full((8,), 0.3)) == highest
    assert solve_alpha(adv_equal, torch.full((8,), 0.3)) == lowest
    one = solve_alpha(torch.tensor([0.7]), torch.tensor([0.2]))
    assert torch.isfinite(one) and one.dim() == 0


def test_huge_advantages_do_not_overflow_to_nan():
    adv = torch.tensor([300.0, -300.0] * 4)
    alpha = solve_alpha(adv, torch.rand(8))
    assert torch.isfinite(alpha)


def test_result_is_a_0_dim_tensor_on_the_input_dtype():
    a = solve_alpha(torch.randn(8, dtype=torch.float64), torch.rand(8, dtype=torch.float64))
    assert a.dim() == 0 and a.dtype == torch.float64
    b = solve_alpha(torch.randn(8).bfloat16(), torch.rand(8).bfloat16())
    assert b.dtype == torch.float32  # statistics run in at least float32


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"advantages": torch.tensor([1.0, float("nan")])}, "advantages"),
        ({"losses": torch.tensor([1.0, float("inf")])}, "losses"),
        ({"advantages": torch.tensor([]), "losses": torch.tensor([])}, "empty"),
        ({"advantages": torch.zeros(3)}, "shape"),
        ({"advantages": torch.zeros(2, 1)}, "advantages"),
        ({"lam": 0.0}, "lam"),
        ({"lam": -1.0}, "lam"),
        ({"alpha_min": 2.0, "alpha_max": 1.0}, "alpha_min"),
        ({"iters": 0}, "iters"),
        ({"tol": -1.0}, "tol"),
    ],
)
def test_invalid_input_names_the_argument(kwargs, name):
    args = {"advantages": torch.tensor([0.5, -0.5]), "losses": torch.tensor([0.1, 0.2]), **kwargs}
    with pytest.raises(ValueError, match=name):
        solve_alpha(**args)


def _compiled_matches_eager(fn, *args, **kwargs):
    torch._dynamo.reset()
    compiled = torch.compile(fn, fullgraph=True, backend="eager")
    return compiled(*args, **kwargs), fn(*args, **kwargs)


def test_solve_alpha_compiles_without_graph_breaks():
    adv, losses = torch.randn(16), torch.rand(16)
    got, want = _compiled_matches_eager(solve_alpha, adv, losses, lam=5e-2)
    assert torch.equal(got, want)


@pytest.mark.gpu
def test_solve_alpha_does_not_synchronise_with_the_host():
    adv, losses = torch.randn(64, device="cuda"), torch.rand(64, device="cuda")
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        alpha = solve_alpha(adv, losses, check_finite=False)
    finally:
        torch.cuda.set_sync_debug_mode("default")
    assert alpha.device.type == "cuda"


def bisect_loop(lo, hi, c, tol, iters):
    """The printed loop, one midpoint at a time (reference for the blocked ``bisect``)."""
    steps = 0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        steps += 1
        f = float(
            stationarity_f(
                torch.tensor(mid, dtype=torch.float64), torch.tensor(c, dtype=torch.float64)
            )
        )
        if abs(f) < tol:
            return mid, mid, steps
        if f > 0:
            hi = mid
        else:
            lo = mid
    return lo, hi, steps


@pytest.mark.parametrize("iters", [1, 5, 10, 11, 20, 23])
@pytest.mark.parametrize("tol", [0.0, 1e-5, 1e-2, 1.0])
def test_blocked_bisection_equals_the_one_point_loop(iters, tol):
    from arfm.core.alpha import bisect

    gen = torch.Generator().manual_seed(iters)
    for _ in range(20):
        lo = float(torch.rand((), generator=gen, dtype=torch.float64)) * 0.01
        hi = lo + float(torch.rand((), generator=gen, dtype=torch.float64)) * 10
        c = float(torch.rand((), generator=gen, dtype=torch.float64)) * 1000
        want = bisect_loop(lo, hi, c, tol, iters)
        t = torch.tensor
        got_lo, got_hi, steps = bisect(
            t(lo, dtype=torch.float64),
            t(hi, dtype=torch.float64),
            t(c, dtype=torch.float64),
            tol,
            iters,
        )
        assert int(steps) == want[2]
        assert float(got_lo) == pytest.approx(want[0], rel=1e-12, abs=1e-300)
        assert float(got_hi) == pytest.approx(want[1], rel=1e-12, abs=1e-300)
