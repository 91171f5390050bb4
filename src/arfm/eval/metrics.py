"""Evaluation metrics of docs/benchmark.md: success rate with its 95% Wilson interval, NBT, and
intervals on the difference of two methods' success rates (Newcombe's, and a bootstrap over
training seeds and episodes)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

#: The 97.5% quantile of the standard normal distribution: z of a two-sided 95% interval.
Z_95 = 1.959963984540054


def success_rate(successes: Sequence[bool]) -> float:
    """The fraction of successful episodes."""
    if len(successes) == 0:
        raise ValueError("success rate of zero episodes is undefined")
    return sum(bool(s) for s in successes) / len(successes)


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion ``successes / n``.

        p = k / n,  c = (p + z^2 / 2n) / (1 + z^2 / n),
        h = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2),   interval = [c - h, c + h]

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at k = 0 or n,
    which matters for success rates near 0 or 1 (a perfect 50/50 gives [0.929, 1]).
    """
    if n < 1:
        raise ValueError(f"the Wilson interval needs n >= 1 episodes, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n] = [0, {n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # At k = 0 (k = n) the bound is exactly 0 (1); say so rather than a rounding residue.
    low = 0.0 if successes == 0 else center - half
    high = 1.0 if successes == n else center + half
    return low, high


def newcombe_interval(k1: int, n1: int, k2: int, n2: int, z: float = Z_95) -> tuple[float, float]:
    """The interval of p1 - p2 = k1/n1 - k2/n2 from the two Wilson intervals (Newcombe 1998,
    method 10, the hybrid score interval):

        L = d - sqrt((p1 - l1)^2 + (u2 - p2)^2),   U = d + sqrt((u1 - p1)^2 + (p2 - l2)^2)

    It treats every episode as independent, so it leaves out the spread between training seeds
    (:func:`seed_bootstrap_difference` keeps it)."""
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = wilson_interval(k1, n1, z), wilson_interval(k2, n2, z)
    d = p1 - p2
    return d - math.hypot(p1 - l1, u2 - p2), d + math.hypot(u1 - p1, p2 - l2)


def seed_bootstrap_difference(
    a: Sequence[tuple[int, int]],
    b: Sequence[tuple[int, int]],
    *,
    paired: bool = True,
    n_boot: int = 10_000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """The pooled SR of ``a`` minus that of ``b`` with a percentile interval from a two-level
    bootstrap: training seeds drawn with replacement, then each drawn seed's episodes with
    replacement. ``a`` and ``b`` hold (successes, episodes) per training seed; ``paired`` draws
    the same seed indices for both (seed k of each method shares its data order and
    initialisation, as the bench trains them), else each method's seeds apart.

    Redrawing a seed's n episodes from its own success rate p is a Binomial(n, p) count, which
    is how the episodes are drawn here. Returns (difference, low, high)."""
    return seed_bootstrap_statistic(
        [[c] for c in a], [[c] for c in b], lambda sr: sr[..., 0],
        paired=paired, n_boot=n_boot, level=level, seed=seed,
    )  # fmt: skip


def seed_bootstrap_statistic(
    a: Sequence[Sequence[tuple[int, int]]],
    b: Sequence[Sequence[tuple[int, int]]],
    statistic: Callable,
    *,
    paired: bool = True,
    n_boot: int = 10_000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """:func:`seed_bootstrap_difference` for a statistic of several success rates: ``a`` and
    ``b`` hold, per training seed, (successes, episodes) per column (e.g. a continual
    sequence's (stage, suite) cells); ``statistic`` maps the columns' SRs pooled over the seeds,
    an array [..., columns], to a value per leading index (e.g. their mean, or an NBT). Returns
    statistic(a) − statistic(b) on the data with the bootstrap's percentile interval."""
    import numpy as np

    if not a or not b:
        raise ValueError("a difference needs at least one training seed per method")
    if paired and len(a) != len(b):
        raise ValueError(f"paired seeds need as many seeds per method, got {len(a)} and {len(b)}")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)

    def counts(cells):
        k, n = (np.array([[c[i] for c in row] for row in cells], dtype=np.int64) for i in (0, 1))
        if k.ndim != 2 or (n < 1).any() or (k < 0).any() or (k > n).any():
            raise ValueError(f"each seed needs 0 <= successes <= episodes >= 1, got {cells}")
        return k, n  # [seeds, columns]

    (ka, na), (kb, nb) = counts(a), counts(b)
    if ka.shape[1] != kb.shape[1]:
        raise ValueError(f"both need the same columns, got {ka.shape[1]} and {kb.shape[1]}")

    def draws(k, n, idx):
        successes = rng.binomial(n[idx], k[idx] / n[idx])  # [n_boot, seeds, columns]
        return statistic(successes.sum(axis=1) / n[idx].sum(axis=1))

    ia = rng.integers(0, len(a), size=(n_boot, len(a)))
    ib = ia if paired else rng.integers(0, len(b), size=(n_boot, len(b)))
    diffs = draws(ka, na, ia) - draws(kb, nb, ib)
    point = float(
        statistic(ka.sum(axis=0) / na.sum(axis=0)) - statistic(kb.sum(axis=0) / nb.sum(axis=0))
    )
    tail = (1 - level) / 2
    low, high = np.quantile(diffs, [tail, 1 - tail])
    return point, float(low), float(high)


def paired_state_bootstrap_difference(
    a, b, *, n_boot: int = 10_000, level: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """The SR of ``a`` minus that of ``b`` where both met the same evaluation states, with a
    percentile interval from a bootstrap that draws training seeds and states jointly for both
    (:func:`paired_state_bootstrap`). Returns (difference, low, high)."""
    return paired_state_bootstrap(
        [a, b], lambda m: m[0] - m[1], n_boot=n_boot, level=level, seed=seed
    )


def paired_state_bootstrap(
    outcomes, statistic: Callable, *, n_boot: int = 10_000, level: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """A statistic of several methods' SRs where all met the same evaluation states, with a
    percentile interval from a bootstrap that draws training seeds and states jointly for all.

    ``outcomes``: one array [seeds, states] (0/1) per method, row k the training seed k of each
    method, column j the same state (task, episode, noise level) for every seed and method, as
    the bench evaluates them. Each draw takes S seed rows and E state columns with replacement,
    the same for every method; ``statistic`` maps the methods' SRs over the drawn cells, an array
    [methods, draws] (or [methods] for the data), to a value per draw. The correlation of the
    methods on a state (all succeed where it is easy) is kept, and the spread of the states
    counts as well as that of the seeds. A draw whose statistic is not finite (a ratio over a
    gap of 0) is left out of the interval. Returns (statistic on the data, low, high).
    """
    import numpy as np

    shapes = [np.shape(o) for o in outcomes]
    if not shapes or len(set(shapes)) != 1 or len(shapes[0]) != 2 or 0 in shapes[0]:
        raise ValueError(f"outcomes must be arrays [seeds, states] of one shape, got {shapes}")
    arrays = np.asarray(outcomes, dtype=np.float64)  # [methods, seeds, states]
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1), got {level}")
    rng = np.random.default_rng(seed)
    _, n_seeds, n_states = arrays.shape
    rows = rng.multinomial(n_seeds, np.full(n_seeds, 1 / n_seeds), size=n_boot)  # [n_boot, S]
    cols = rng.multinomial(n_states, np.full(n_states, 1 / n_states), size=n_boot)  # [n_boot, E]
    means = np.einsum("bs,mse,be->mb", rows, arrays, cols) / (n_seeds * n_states)
    with np.errstate(divide="ignore", invalid="ignore"):
        draws = np.asarray(statistic(means), dtype=np.float64)
        point = float(statistic(arrays.mean(axis=(1, 2))))
    draws = draws[np.isfinite(draws)]
    if not draws.size:
        raise ValueError("the statistic is not finite in any bootstrap draw")
    tail = (1 - level) / 2
    low, high = np.quantile(draws, [tail, 1 - tail])
    return point, float(low), float(high)


def negative_backward_transfer(
    sr_after_stage: Sequence[float], sr_after_last: Sequence[float]
) -> float:
    """NBT of a continual-learning sequence of T stages (docs/benchmark.md):

        NBT = 1 / (T - 1) * sum_{i < T} max(0, SR_i - SR_i^T)

    ``sr_after_stage[i]`` is SR_i, the success rate on stage i's tasks measured right after
    training stage i, and ``sr_after_last[i]`` is SR_i^T, the success rate on the same tasks
    after the last stage, for the T - 1 stages before the last (the last stage cannot be
    forgotten). Only forgetting counts; improvements are clipped at 0.
    """
    if len(sr_after_stage) != len(sr_after_last):
        raise ValueError(
            f"need one SR after the last stage per earlier stage: got {len(sr_after_stage)} "
            f"and {len(sr_after_last)} values"
        )
    if len(sr_after_stage) == 0:
        raise ValueError("NBT needs at least two stages (one stage before the last)")
    for value in (*sr_after_stage, *sr_after_last):
        if not 0 <= value <= 1:
            raise ValueError(f"success rates must be in [0, 1], got {value}")
    drops = [max(0.0, a - b) for a, b in zip(sr_after_stage, sr_after_last, strict=True)]
    return sum(drops) / len(drops)
