"""Action perturbation of the evaluation protocol (docs/benchmark.md).

Every executed action gets independent Gaussian noise N(0, sigma^2) on each of its dimensions,
in the environment's action space, and is then clipped to the action bounds [-1, 1].
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from arfm.envs.env import MetaWorldEnv, Step

ACTION_LOW, ACTION_HIGH = -1.0, 1.0


MAX_SIGMA = 1.0
"""The largest action-noise sigma: actions live in [-1, 1], so a sigma above 1 only makes the
clipped action a coin toss between the bounds (the paper's levels are at most 0.3)."""


def check_sigma(sigma: float) -> None:
    """Raise a ValueError unless ``sigma`` is a number in [0, :data:`MAX_SIGMA`]."""
    if isinstance(sigma, bool) or not (np.isfinite(sigma) and 0 <= sigma <= MAX_SIGMA):
        raise ValueError(
            f"action-noise sigma must be in [0, {MAX_SIGMA:g}] (actions are clipped to [-1, 1]), "
            f"got {sigma!r}"
        )


def perturb(action: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``clip(action + N(0, sigma^2 I), -1, 1)`` as float32, same shape as ``action`` [..., D_a].

    With sigma = 0 nothing is drawn from ``rng``, so noise-free runs do not consume the stream.
    """
    action = np.asarray(action, dtype=np.float64)
    if sigma > 0:
        action = action + sigma * rng.standard_normal(action.shape)
    return np.clip(action, ACTION_LOW, ACTION_HIGH).astype(np.float32)


class ActionNoiseEnv:
    """Wraps a :class:`MetaWorldEnv` so that ``step`` executes the perturbed action.

    ``reset(state_seed, rng)`` takes the episode's noise stream; ``Step.action`` is the action
    that was executed (noise added, clipped).
    """

    def __init__(self, env: MetaWorldEnv, sigma: float) -> None:
        check_sigma(sigma)
        self.env = env
        self.sigma = float(sigma)
        self._rng: np.random.Generator | None = None

    def reset(self, state_seed: int, rng: np.random.Generator) -> np.ndarray:
        self._rng = rng
        return self.env.reset(state_seed)

    def step(self, action: np.ndarray) -> Step:
        if self._rng is None:
            raise RuntimeError("call reset(state_seed, rng) before step()")
        return self.env.step(perturb(action, self.sigma, self._rng))
