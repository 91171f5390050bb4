"""Return-to-go and the leave-one-out advantage R* (paper Eq. RL_adv; docs/algorithm.md).

Frames of many episodes are concatenated into one array [N]; ``episode_index`` [N] says which
episode each frame belongs to (each episode's frames contiguous and in time order, as in a
LeRobotDataset).

    G_t  = sum_{k >= t} gamma^(k - t) r_k                  (within t's episode; default gamma = 1)
    per_step normalisation: G_t / (T - t)                 (T - t frames remain, t counted)
    R*_k = K / (K - 1) * (G_k - mean_{i in group} G_i)    (= G_k - mean of the *other* K - 1)
    standardize: R*_k is further divided by the group's (population) standard deviation of G.

A group of one sample, or a group whose returns are all equal, has no comparison to offer: its
advantages are 0.
"""

from __future__ import annotations

from typing import Literal

import torch

RtgNormalization = Literal["none", "per_step"]
RTG_NORMALIZATIONS: tuple[str, ...] = ("none", "per_step")


def _as_1d(name: str, x, dtype: torch.dtype | None = None) -> torch.Tensor:
    t = torch.as_tensor(x)
    if t.dim() != 1:
        raise ValueError(f"{name} must be one-dimensional [N], got shape {tuple(t.shape)}")
    return t.to(dtype) if dtype is not None else t


def episode_starts(episode_index: torch.Tensor) -> torch.Tensor:
    """Bool [N]: True at the first frame of each episode. Raises if an episode is split."""
    n = episode_index.shape[0]
    starts = torch.ones(n, dtype=torch.bool, device=episode_index.device)
    if n > 1:
        starts[1:] = episode_index[1:] != episode_index[:-1]
    n_runs = int(starts.sum())
    n_unique = int(torch.unique(episode_index).numel())
    if n_runs != n_unique:
        raise ValueError(
            "episode_index: the frames of each episode must be contiguous "
            f"({n_unique} episodes appear as {n_runs} separate runs)"
        )
    return starts


def return_to_go(
    rewards,
    episode_index,
    gamma: float = 1.0,
    normalization: RtgNormalization = "none",
) -> torch.Tensor:
    """G_t for every frame of concatenated episodes; rewards [N], episode_index [N] -> [N].

    Solved as the linear recurrence G_t = r_t + gamma * G_{t+1} (G = 0 past an episode's last
    frame) by a parallel scan: log2(N) vectorised doubling steps, each a sum of non-negatively
    weighted terms, so there is no cancellation whatever gamma or the episode length.
    Computes and returns float64.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    if normalization not in RTG_NORMALIZATIONS:
        raise ValueError(
            f"rtg_normalization must be one of {RTG_NORMALIZATIONS}, got {normalization!r}"
        )
    r = _as_1d("rewards", rewards, torch.float64)
    ep = _as_1d("episode_index", episode_index).to(r.device)
    if ep.shape != r.shape:
        raise ValueError(
            f"rewards {tuple(r.shape)} and episode_index {tuple(ep.shape)} must have one length"
        )
    n = r.shape[0]
    if n == 0:
        return r.clone()
    if not bool(torch.isfinite(r).all()):
        raise ValueError("rewards contains NaN or inf")
    starts = episode_starts(ep)

    # G_t = b_t + a_t * G_{t+s}: start with s = 1, a_t = gamma if t+1 is in t's episode.
    same_next = torch.zeros(n, dtype=torch.bool, device=r.device)
    same_next[:-1] = ~starts[1:]
    a = torch.where(same_next, torch.full_like(r, gamma), torch.zeros_like(r))
    b = r.clone()
    s = 1
    while s < n:
        a_next = torch.zeros_like(a)
        b_next = torch.zeros_like(b)
        a_next[: n - s] = a[s:]
        b_next[: n - s] = b[s:]
        b = b + a * b_next
        a = a * a_next
        s *= 2
    g = b

    if normalization == "per_step":
        g = g / remaining_steps(starts).to(g.dtype)
    return g


def remaining_steps(starts: torch.Tensor) -> torch.Tensor:
    """T - t for every frame (the number of frames from t to its episode's end, t included)."""
    n = starts.shape[0]
    start_pos = torch.nonzero(starts).flatten()
    lengths = torch.diff(start_pos, append=torch.tensor([n], device=starts.device))
    episode_of = torch.cumsum(starts.to(torch.int64), 0) - 1
    position = torch.arange(n, device=starts.device) - start_pos[episode_of]
    return lengths[episode_of] - position


def leave_one_out_advantage(returns, group_index, standardize: bool = True) -> torch.Tensor:
    """R*_k = K/(K-1) (G_k - mean of k's group), optionally / the group's std. [N] -> [N].

    ``group_index`` [N] labels each sample's group (task, suite, or all 0); groups need not be
    contiguous. K is the size of the sample's group. Float64.
    """
    g = _as_1d("returns", returns, torch.float64)
    groups = _as_1d("group_index", group_index).to(g.device)
    if groups.shape != g.shape:
        raise ValueError(
            f"returns {tuple(g.shape)} and group_index {tuple(groups.shape)} must have one length"
        )
    if g.numel() == 0:
        return g.clone()
    if not bool(torch.isfinite(g).all()):
        raise ValueError("returns contains NaN or inf")
    _, inverse, counts = torch.unique(groups, return_inverse=True, return_counts=True)
    k = counts.to(g.dtype)
    sums = torch.zeros_like(k).index_add_(0, inverse, g)
    mean = sums / k
    centred = g - mean[inverse]
    k_i = k[inverse]
    adv = torch.where(k_i > 1, k_i / (k_i - 1).clamp_min(1) * centred, torch.zeros_like(g))
    if standardize:
        var = torch.zeros_like(k).index_add_(0, inverse, centred.square()) / k
        std = var.sqrt()[inverse]
        # Relative threshold: returns equal up to rounding count as equal.
        scale = g.abs().max().clamp_min(1.0)
        flat = std <= 1e-12 * scale
        adv = torch.where(flat, torch.zeros_like(adv), adv / torch.where(flat, 1.0, std))
    return adv
