"""Success rate, the 95% Wilson interval and NBT against hand-computed values."""

import math

import numpy as np
import pytest

from arfm.eval.metrics import (
    Z_95,
    negative_backward_transfer,
    newcombe_interval,
    paired_state_bootstrap_difference,
    seed_bootstrap_difference,
    success_rate,
    wilson_interval,
)


def test_z_is_the_two_sided_95_percent_normal_quantile():
    # Phi(z) = 0.975  <=>  erf(z / sqrt 2) = 0.95
    assert math.erf(Z_95 / math.sqrt(2)) == pytest.approx(0.95, abs=1e-12)


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        # By hand with z = 1.96: p = 0.8, z^2 = 3.8416, d = 1 + z^2/n = 1.38416,
        # centre = (0.8 + 0.19208) / d = 0.716738, half = 1.96/d * sqrt(0.016 + 0.009604) = 0.226581
        (8, 10, 0.490157, 0.943319),
        # k = 0: centre = half = 0.19208 / 1.38416 = 0.138770
        (0, 10, 0.0, 0.277540),
        (10, 10, 0.722460, 1.0),
        # p = 0.5, n = 100: centre 0.5, half = 1.96 / 1.038416 * sqrt(0.0025 + 0.00009604) = 0.096170
        (50, 100, 0.403830, 0.596170),
    ],
)
def test_wilson_interval_matches_hand_computed_values(k, n, low, high):
    lo, hi = wilson_interval(k, n, z=1.96)
    assert lo == pytest.approx(low, abs=2e-6) and hi == pytest.approx(high, abs=2e-6)


def test_wilson_interval_is_inside_zero_one_and_contains_the_estimate():
    for n in (1, 7, 50):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert 0 <= lo <= k / n <= hi <= 1


def test_wilson_interval_refuses_impossible_counts():
    with pytest.raises(ValueError, match="n >= 1"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)


def test_success_rate():
    assert success_rate([True, False, True, True]) == 0.75
    with pytest.raises(ValueError, match="zero episodes"):
        success_rate([])


def test_nbt_counts_only_forgetting():
    # T = 3 stages: stage 1 forgot 0.3, stage 2 improved (counts 0): (0.3 + 0) / 2
    assert negative_backward_transfer([0.8, 0.6], [0.5, 0.7]) == pytest.approx(0.15)
    assert negative_backward_transfer([0.9], [0.9]) == 0.0
    assert negative_backward_transfer([1.0, 1.0, 1.0], [0.0, 0.5, 1.0]) == pytest.approx(0.5)


def test_nbt_refuses_mismatched_or_empty_inputs():
    with pytest.raises(ValueError, match="one SR after the last stage"):
        negative_backward_transfer([0.5, 0.4], [0.5])
    with pytest.raises(ValueError, match="at least two stages"):
        negative_backward_transfer([], [])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        negative_backward_transfer([1.5], [0.5])


@pytest.mark.parametrize(
    ("k1", "n1", "k2", "n2", "low", "high"),
    [  # Newcombe (1998), Statistics in Medicine 17:873, Table II, method 10
        (56, 70, 48, 80, 0.0524, 0.3339),
        (9, 10, 3, 10, 0.1705, 0.8090),
        (6, 7, 2, 7, 0.0582, 0.8062),
        (5, 56, 0, 29, -0.0381, 0.1926),
    ],
)
def test_newcombe_interval_matches_the_published_examples(k1, n1, k2, n2, low, high):
    got = newcombe_interval(k1, n1, k2, n2)
    assert got == pytest.approx((low, high), abs=5e-5)
    swapped = newcombe_interval(k2, n2, k1, n1)  # the difference the other way round
    assert swapped == pytest.approx((-got[1], -got[0]), abs=1e-12)


def _reference_bootstrap(a, b, n_boot, rng):
    """The two-level bootstrap as a slow loop over explicit episode lists (paired seeds)."""
    import numpy as np

    eps_a = [np.array([1] * k + [0] * (n - k)) for k, n in a]
    eps_b = [np.array([1] * k + [0] * (n - k)) for k, n in b]
    out = []
    for _ in range(n_boot):
        idx = rng.integers(0, len(a), len(a))
        draw_a = [rng.choice(eps_a[i], len(eps_a[i])) for i in idx]
        draw_b = [rng.choice(eps_b[i], len(eps_b[i])) for i in idx]
        out.append(np.concatenate(draw_a).mean() - np.concatenate(draw_b).mean())
    return np.quantile(out, [0.025, 0.975])


def test_seed_bootstrap_matches_a_slow_reference_loop():
    import numpy as np

    a, b = [(30, 40), (22, 40), (35, 40)], [(20, 40), (25, 40), (18, 40)]
    point, low, high = seed_bootstrap_difference(a, b, n_boot=20_000, seed=1)
    assert point == pytest.approx(87 / 120 - 63 / 120)
    ref_low, ref_high = _reference_bootstrap(a, b, 4000, np.random.default_rng(2))
    assert low == pytest.approx(ref_low, abs=0.015) and high == pytest.approx(ref_high, abs=0.015)
    assert seed_bootstrap_difference(a, b, n_boot=500, seed=3) == seed_bootstrap_difference(
        a, b, n_boot=500, seed=3
    )  # reproducible for a seed


def test_a_statistic_of_several_cells_matches_a_slow_reference_loop():
    import numpy as np

    from arfm.eval.metrics import seed_bootstrap_statistic

    # two cells per seed; the statistic: how much the first cell's SR exceeds the second's
    a = [[(30, 40), (10, 40)], [(25, 40), (20, 40)], [(35, 40), (12, 40)]]
    b = [[(20, 40), (18, 40)], [(22, 40), (22, 40)], [(26, 40), (20, 40)]]

    def drop(sr):
        return np.maximum(0.0, sr[..., 0] - sr[..., 1])

    point, low, high = seed_bootstrap_statistic(a, b, drop, n_boot=20_000, seed=1)
    assert point == pytest.approx((90 - 42) / 120 - max(0, (68 - 60) / 120))
    rng = np.random.default_rng(2)
    out = []
    for _ in range(4000):  # seeds drawn with replacement, then each cell's episodes
        idx = rng.integers(0, 3, 3)

        def stat(cells, idx=idx):
            sr = []
            for col in range(2):
                eps = [
                    np.array([1] * cells[i][col][0] + [0] * (40 - cells[i][col][0])) for i in idx
                ]
                sr.append(np.concatenate([rng.choice(e, 40) for e in eps]).mean())
            return max(0.0, sr[0] - sr[1])

        out.append(stat(a) - stat(b))
    ref_low, ref_high = np.quantile(out, [0.025, 0.975])
    assert low == pytest.approx(ref_low, abs=0.02) and high == pytest.approx(ref_high, abs=0.02)
    with pytest.raises(ValueError, match="the same columns"):
        seed_bootstrap_statistic([[(1, 2)]], [[(1, 2), (1, 2)]], drop)


def test_seeds_that_disagree_widen_the_interval_beyond_the_episode_only_one():
    steady = [(20, 40), (20, 40), (20, 40)]
    spread = [(5, 40), (20, 40), (35, 40)]  # the same pooled SR, seeds far apart
    ref = [(20, 40), (20, 40), (20, 40)]
    _, lo_steady, hi_steady = seed_bootstrap_difference(steady, ref, seed=0)
    _, lo_spread, hi_spread = seed_bootstrap_difference(spread, ref, seed=0)
    assert hi_spread - lo_spread > 1.5 * (hi_steady - lo_steady)
    newcombe = newcombe_interval(60, 120, 60, 120)
    assert lo_spread < newcombe[0] and hi_spread > newcombe[1]
    # one seed each: the episodes alone, close to Newcombe's interval
    _, low, high = seed_bootstrap_difference([(300, 400)], [(260, 400)], seed=0)
    assert (low, high) == pytest.approx(newcombe_interval(300, 400, 260, 400), abs=0.01)


def test_seed_bootstrap_refuses_what_it_cannot_pair():
    with pytest.raises(ValueError, match="as many seeds"):
        seed_bootstrap_difference([(1, 2)], [(1, 2), (2, 2)])
    assert seed_bootstrap_difference([(1, 2)], [(1, 2), (2, 2)], paired=False, n_boot=10)
    with pytest.raises(ValueError, match="successes <= episodes"):
        seed_bootstrap_difference([(3, 2)], [(1, 2)])


def test_paired_state_bootstrap_is_the_state_bootstrap_of_one_seed_and_keeps_the_pairing():
    rng = np.random.default_rng(4)
    a = (rng.random((1, 2000)) < 0.6).astype(float)
    b = a.copy()
    flip = rng.choice(2000, 100, replace=False)  # b fails 100 states that a solves or fails
    b[0, flip] = 0.0
    point, low, high = paired_state_bootstrap_difference(a, b, n_boot=20_000, seed=1)
    d = (a - b)[0]
    assert point == pytest.approx(d.mean())
    # One seed: a bootstrap over states of the mean difference, ~ point ± 1.96 sd / sqrt(E).
    half = 1.959964 * d.std() / np.sqrt(d.size)
    assert low == pytest.approx(point - half, abs=0.1 * half)
    assert high == pytest.approx(point + half, abs=0.1 * half)
    # The same SRs as independent samples would give a much wider Newcombe interval.
    ka, kb, n = int(a.sum()), int(b.sum()), a.size
    n_low, n_high = newcombe_interval(ka, n, kb, n)
    assert high - low < 0.5 * (n_high - n_low)
    # Equal outcomes: no difference in any draw; seeds resampled as rows of the pair.
    same = np.tile(a, (3, 1))
    assert paired_state_bootstrap_difference(same, same, n_boot=200) == (0.0, 0.0, 0.0)
    seeds = np.stack([np.ones(50), np.zeros(50), np.zeros(50)])  # seed 0 alone differs
    _, low, high = paired_state_bootstrap_difference(seeds, np.zeros((3, 50)), n_boot=5000)
    assert low == 0.0 and high == 1.0  # the draws of 0 to 3 copies of seed 0, among 3 rows
    with pytest.raises(ValueError, match="one shape"):
        paired_state_bootstrap_difference(a, np.zeros((2, 2000)))
