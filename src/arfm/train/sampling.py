"""Which frames make a step's batch: seeded epochs (uniform), or draws by advantage.

Both samplers answer ``rows(step, rank)`` -> frame positions [B] of one process's slice of the
global batch, from nothing but (seed, step): a resumed run draws exactly the batches an
uninterrupted one would, and N processes together draw the global batch one process would.

Why advantage sampling exists (beside the paper's in-batch softmax, which stays the default):
in-batch weights ``softmax(alpha R*)`` of a uniformly drawn batch estimate the gradient of the
reweighted data distribution ``p_i ∝ exp(alpha R*_i)``, but when the good frames are a small share
of the data, most of the batch carries weight ~0 and the effective batch is small (ESS). Drawing
the frames from ``p`` itself and weighting them uniformly estimates the same expected gradient
with every sample of the batch carrying it. Each task keeps its share of the frames, so a task
whose standardised advantages happen to have a heavier upper tail does not take over the batch.
"""

from __future__ import annotations

import functools
import math
import warnings

import torch

SEED_STRIDE = 1_000_003


class ShareShortfallWarning(UserWarning):
    """Advantage sampling draws from more of the frames than its target share asks."""


class EpochSampler:
    """Frame positions for (step, rank): consecutive slices of seeded per-epoch permutations."""

    def __init__(self, n: int, batch: int, world: int, seed: int):
        self.n, self.batch, self.world, self.seed = n, batch, world, seed
        self._epoch, self._perm = -1, None

    def _permutation(self, epoch: int) -> torch.Tensor:
        if epoch != self._epoch:
            g = torch.Generator().manual_seed(self.seed * SEED_STRIDE + 7919 * (epoch + 1))
            self._epoch, self._perm = epoch, torch.randperm(self.n, generator=g)
        return self._perm

    def rows(self, step: int, rank: int) -> torch.Tensor:
        start = (step * self.world + rank) * self.batch
        pos = torch.arange(start, start + self.batch)
        epochs = pos // self.n
        out = torch.empty(self.batch, dtype=torch.long)
        for e in torch.unique(epochs).tolist():
            sel = epochs == e
            out[sel] = self._permutation(e)[pos[sel] % self.n]
        return out


def advantage_probabilities(
    advantages: torch.Tensor,
    task_index: torch.Tensor,
    episode_index: torch.Tensor,
    temperature: float,
    unit: str = "frame",
) -> torch.Tensor:
    """p [N] (float64, sums to 1): within each task softmax(a / temperature) times the task's
    share of the N frames; ``a`` is each frame's advantage [N] (``unit="frame"``) or the mean
    advantage of its episode (``unit="episode"``)."""
    a = advantages.double()
    if unit == "episode":
        _, ep = torch.unique(episode_index, return_inverse=True)
        sums = torch.zeros(int(ep.max()) + 1, dtype=torch.float64).index_add_(0, ep, a)
        counts = torch.bincount(ep).double()
        a = (sums / counts)[ep]
    elif unit != "frame":
        raise ValueError(f"unit must be frame or episode, got {unit!r}")
    p = torch.empty_like(a)
    n = len(a)
    for task in torch.unique(task_index).tolist():
        sel = task_index == task
        p[sel] = torch.softmax(a[sel] / temperature, 0) * (int(sel.sum()) / n)
    return p


def effective_share(p: torch.Tensor) -> float:
    """1 / (N sum p_i^2) of a distribution p [N] over frames: the share of the frames it
    effectively draws from (1 for uniform, 1/N for a single frame)."""
    return float(1.0 / (len(p) * (p.double() ** 2).sum()))


def temperature_for_share(
    advantages: torch.Tensor,
    task_index: torch.Tensor,
    episode_index: torch.Tensor,
    target_share: float,
    unit: str = "frame",
    bounds: tuple[float, float] = (1e-3, 1e3),
    iters: int = 60,
) -> float:
    """The temperature T at which :func:`advantage_probabilities` draws from ``target_share`` of
    the frames (:func:`effective_share`), by bisection on log T within ``bounds``.

    The share is 1 / (N times the collision probability of p); within each task p is a Gibbs
    distribution of the advantages at temperature T, whose collision probability falls as T
    rises, so the share increases with T and the root is unique. A target beyond what the bounds
    reach gives the nearer bound (all advantages equal: every T draws uniformly, share 1, and the
    lower bound is returned; it changes nothing there)."""
    if not 0.0 < target_share <= 1.0:
        raise ValueError(f"target_share must be in (0, 1], got {target_share}")

    def share(t: float) -> float:
        return effective_share(
            advantage_probabilities(advantages, task_index, episode_index, t, unit)
        )

    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    if share(math.exp(lo)) >= target_share:
        return bounds[0]
    if share(math.exp(hi)) <= target_share:
        return bounds[1]
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if share(math.exp(mid)) < target_share:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


def share_shortfall(
    reached: float, target: float, option: str = "--data.sampling_target_share"
) -> str | None:
    """Why the sampler draws from more than ``target`` of the frames, or None when it reaches it.

    The narrowest distribution :func:`advantage_probabilities` reaches (T at its lower bound)
    draws each task's best-scored unit alone, so a task of n episodes sampled by episode never
    goes below about 1/n of its frames: a target under that gets that floor."""
    if reached <= target * 1.01:
        return None
    return (
        f"the sampler cannot draw from as few as {target:g} of the frames: at its lowest "
        f"temperature it draws from {reached:.3g} of them (each task's best-scored episodes alone; "
        f"a task with n episodes stays above about 1/n). Give {option} of at least "
        f"{reached:.2g}, or more demonstrations per task, to say what is meant"
    )


class AdvantageSampler:
    """Frame positions drawn i.i.d. (with replacement) from :func:`advantage_probabilities`."""

    def __init__(
        self,
        advantages: torch.Tensor,
        task_index: torch.Tensor,
        episode_index: torch.Tensor,
        data,
        world: int,
        seed: int,
    ):
        if not torch.isfinite(advantages).all():
            raise ValueError("advantage sampling: the labels hold NaN or inf advantages")
        self.temperature = data.sampling_temperature
        if self.temperature == "auto":
            self.temperature = temperature_for_share(
                advantages, task_index, episode_index, data.sampling_target_share,
                data.sampling_unit,
            )  # fmt: skip
        self.p = advantage_probabilities(
            advantages, task_index, episode_index, self.temperature, data.sampling_unit
        )
        self.batch, self.world, self.seed = data.batch_size, world, seed
        if data.sampling_temperature == "auto":
            shortfall = share_shortfall(self.effective_fraction, data.sampling_target_share)
            if shortfall:
                warnings.warn(shortfall, ShareShortfallWarning, stacklevel=2)

    @functools.cached_property
    def effective_fraction(self) -> float:
        """1 / (N sum p_i^2): the share of the frames the distribution effectively draws from."""
        return effective_share(self.p)

    def rows(self, step: int, rank: int) -> torch.Tensor:
        g = torch.Generator().manual_seed(self.seed * SEED_STRIDE + 104_729 * (step + 1))
        total = torch.multinomial(self.p, self.batch * self.world, replacement=True, generator=g)
        return total[rank * self.batch : (rank + 1) * self.batch]
