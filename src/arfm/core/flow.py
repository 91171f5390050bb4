"""The flow-matching time convention of arfm — stated here once, used everywhere (docs/algorithm.md).

We follow LeRobot's / openpi's pi0 convention so that LeRobot policies plug in unchanged:

    noise      eps ~ N(0, I)                       [B, H, D_a]
    data       A   (an action chunk)               [B, H, D_a]
    time       t in (0, 1]                         [B]
    path       x_t = t * eps + (1 - t) * A         (t = 1 is pure noise, t = 0 is data)
    velocity   u_t = eps - A                       (d x_t / d t, constant along the path)
    training   t ~ Beta(1.5, 1) * 0.999 + 0.001    (pi0; "uniform" is the paper's U(0, 1) option)
    inference  x_1 = eps, then N Euler steps x <- x + dt * v(x, t) with dt = -1/N (default N = 10)

The paper's tau is 1 - t. Nothing else in arfm re-derives x_t or u_t: call these functions.

Shape letters (the glossary used across arfm): B batch, H action horizon (chunk length),
D_a action dimension.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from arfm.core.settings import TimeDistribution

TIME_DISTRIBUTIONS: tuple[str, ...] = ("beta", "uniform")

#: pi0's Beta(1.5, 1) time distribution, squeezed into [T_MIN, 1] so that t never reaches 0.
BETA_A = 1.5
T_MIN = 0.001


def _expand_time(time: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """[B] -> [B, 1, ..., 1] so that time broadcasts against a [B, ...] tensor."""
    if time.dim() != 1 or time.shape[0] != like.shape[0]:
        raise ValueError(f"time must have shape [B] = [{like.shape[0]}], got {tuple(time.shape)}")
    return time.reshape(time.shape[0], *([1] * (like.dim() - 1))).to(like.dtype)


def interpolate(actions: torch.Tensor, noise: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
    """The noisy chunk on the path: x_t = t * eps + (1 - t) * A.

    actions, noise: [B, H, D_a] (any [B, ...] works); time: [B]. Returns [B, H, D_a].
    """
    if actions.shape != noise.shape:
        raise ValueError(
            f"actions {tuple(actions.shape)} and noise {tuple(noise.shape)} must have one shape"
        )
    t = _expand_time(time, actions)
    return t * noise + (1 - t) * actions


def target_velocity(actions: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The regression target of the velocity field: u_t = eps - A. [B, H, D_a]."""
    if actions.shape != noise.shape:
        raise ValueError(
            f"actions {tuple(actions.shape)} and noise {tuple(noise.shape)} must have one shape"
        )
    return noise - actions


def sample_time(
    batch_size: int,
    *,
    distribution: TimeDistribution = "beta",
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Training times t in [0.001, 1], shape [B].

    "beta": Beta(1.5, 1) * 0.999 + 0.001 as in pi0, drawn by inverting its CDF (u ** (1/1.5) for
    u ~ U(0, 1)) so that an explicit ``generator`` makes it reproducible.
    "uniform": U(0, 1) * 0.999 + 0.001, the paper's choice, squeezed the same way.
    """
    if distribution not in TIME_DISTRIBUTIONS:
        raise ValueError(f"distribution must be one of {TIME_DISTRIBUTIONS}, got {distribution!r}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    u = torch.rand(batch_size, generator=generator, device=device, dtype=dtype)
    if distribution == "beta":
        u = u.pow(1.0 / BETA_A)
    return u * (1 - T_MIN) + T_MIN


def euler_integrate(
    velocity: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    x1: torch.Tensor,
    num_steps: int = 10,
) -> torch.Tensor:
    """Integrate dx/dt = v(x, t) from t = 1 (noise x1) to t = 0 with ``num_steps`` Euler steps.

    ``velocity(x [B, ...], t [B]) -> [B, ...]``. Returns x_0, the sampled action chunk.
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    dt = -1.0 / num_steps
    x = x1
    batch = x1.shape[0]
    for step in range(num_steps):
        t = torch.full((batch,), 1.0 + step * dt, device=x1.device, dtype=x1.dtype)
        x = x + dt * velocity(x, t)
    return x
