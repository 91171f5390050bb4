"""Evaluation metrics of docs/benchmark.md: success rate with its 95% Wilson interval, and NBT."""

from __future__ import annotations

import math
from collections.abc import Sequence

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
