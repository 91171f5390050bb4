"""Corruption profiles: how scripted demonstrations are perturbed to differ in quality.

Meta-World's scripted experts are closed-loop controllers and shrug off small perturbations:
i.i.d. action noise below std 0.5 barely changes their outcomes (ENVIRONMENT.md). A
:class:`CorruptionProfile` perturbs a whole episode in one of a few ways, so that the
demonstrations of one task differ in quality and some fail:

- ``noise_std``: i.i.d. Gaussian noise on every action dimension (like the evaluation's action perturbation, docs/benchmark.md, but larger);
- ``jitter_std`` / ``jitter_steps``: temporally correlated noise (an Ornstein-Uhlenbeck offset with
  stationary std ``jitter_std`` and correlation time ``jitter_steps``), which the closed loop
  cannot average out the way it averages white noise, so the arm wobbles and loses grasps;
- ``pause_rate`` / ``pause_steps``: at each step, with probability ``pause_rate``, the arm stops
  for a uniformly drawn number of steps in ``pause_steps`` (no motion, gripper command held);
- ``stall_at``: the arm stops for good after a uniformly drawn fraction in ``stall_at`` of the
  clean expert's mean episode length for the task, so the episode makes partial progress and
  then fails at the step limit (unless it succeeded before) — a failure every task can have,
  including those whose expert succeeds under any noise.

The ranks follow the measured success rates over the 34 tasks of all suites, at each task's
step limit (10 episodes each, ``benchmarks/envs.py profiles``): clean 1.00, pauses 0.98,
noise_0.5 0.80, noise_1.0 0.59, jitter 0.40, jitter+pauses 0.35, stall 0.06. Profile indices
and names are part of the dataset contract: append new profiles, never reorder.

This module imports no simulator.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CorruptionProfile:
    """How the scripted expert's actions are perturbed during one demonstration."""

    name: str
    """Short identifier recorded with each episode, e.g. ``noise_0.5``."""
    quality_rank: int
    """Ordinal quality: 0 = the clean expert, higher = worse (measured mean return and success)."""
    noise_std: float = 0.0
    """Std of i.i.d. Gaussian noise added to each action dimension at each step."""
    jitter_std: float = 0.0
    """Stationary std of the temporally correlated (Ornstein-Uhlenbeck) action offset."""
    jitter_steps: float = 10.0
    """Correlation time of the jitter offset, in steps."""
    pause_rate: float = 0.0
    """Probability per step of starting a pause."""
    pause_steps: tuple[int, int] = (10, 40)
    """Inclusive range of a pause's length in steps."""
    stall_at: tuple[float, float] | None = None
    """Range of the stall point as a fraction of the task's clean mean length; None: no stall."""

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("a corruption profile needs a name")
        if self.quality_rank < 0:
            raise ValueError(f"quality_rank must be >= 0, got {self.quality_rank}")
        for field in ("noise_std", "jitter_std"):
            value = getattr(self, field)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{field} must be a finite number >= 0, got {value}")
        if not self.jitter_steps > 0:
            raise ValueError(f"jitter_steps must be > 0, got {self.jitter_steps}")
        if not 0 <= self.pause_rate <= 1:
            raise ValueError(f"pause_rate must be in [0, 1], got {self.pause_rate}")
        low, high = self.pause_steps
        if not 1 <= low <= high:
            raise ValueError(f"pause_steps must satisfy 1 <= min <= max, got {self.pause_steps}")
        if self.stall_at is not None and not 0 <= self.stall_at[0] <= self.stall_at[1]:
            raise ValueError(f"stall_at must satisfy 0 <= min <= max, got {self.stall_at}")

    def parameters(self) -> dict[str, Any]:
        """The profile's settings as JSON-ready values (name and rank excluded)."""
        out = dataclasses.asdict(self)
        del out["name"], out["quality_rank"]
        out["pause_steps"] = list(self.pause_steps)
        out["stall_at"] = None if self.stall_at is None else list(self.stall_at)
        return out


#: The corruption profiles; a profile's index in this tuple is its id in datasets.
CORRUPTION_PROFILES: tuple[CorruptionProfile, ...] = (
    CorruptionProfile("clean", quality_rank=0),
    CorruptionProfile("pauses", quality_rank=1, pause_rate=0.02),
    CorruptionProfile("noise_0.5", quality_rank=2, noise_std=0.5),
    CorruptionProfile("noise_1.0", quality_rank=3, noise_std=1.0),
    CorruptionProfile("jitter", quality_rank=4, jitter_std=0.5, jitter_steps=10.0),
    CorruptionProfile("jitter+pauses", quality_rank=5, jitter_std=0.5, pause_rate=0.02),
    CorruptionProfile("stall", quality_rank=6, stall_at=(0.2, 0.8)),
)
PROFILE_INDEX: dict[str, int] = {p.name: i for i, p in enumerate(CORRUPTION_PROFILES)}


def profile_indices(names: tuple[str, ...] | None) -> tuple[int, ...]:
    """Indices of the named profiles (all profiles for None), validated."""
    if names is None:
        return tuple(range(len(CORRUPTION_PROFILES)))
    if not names:
        raise ValueError("the profile list is empty; leave it out to use every profile")
    unknown = [n for n in names if n not in PROFILE_INDEX]
    if unknown:
        raise ValueError(
            f"unknown corruption profile(s) {unknown}; choose from {', '.join(PROFILE_INDEX)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"a corruption profile is listed twice: {names}")
    return tuple(PROFILE_INDEX[n] for n in names)
