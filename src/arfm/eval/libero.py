"""LIBERO evaluation of a LeRobot policy through LeRobot's own LIBERO environment and
evaluation loop, with the action perturbation of docs/benchmark.md.

LIBERO is not part of arfm's dependencies: it needs ``pip install "lerobot[libero]==0.6.1"``
(robosuite 1.4, mujoco 3.x, the LIBERO package) and downloads its scene assets from the
Hugging Face hub on first use. :func:`check_libero` says so when they are missing.

    results = evaluate_libero("runs/pi0-arfm", suite="libero_10",
                              n_episodes=50, noise_std=0.2, seed=1000)

The policy is a LeRobot pretrained folder (what ``arfm train --policy.type lerobot:...`` and
``lerobot-train`` save); it runs through LeRobot's ``eval_policy_all`` unchanged, and the only
thing arfm adds is :class:`NoisyActions` around each vectorised environment: every executed
action gets N(0, sigma^2) per dimension and is clipped to the action space's bounds.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from arfm.envs.noise import check_sigma
from arfm.eval.metrics import wilson_interval
from arfm.io import atomic_write_text

INSTALL = (
    'pip install "lerobot[libero]==0.6.1" into arfm\'s environment (robosuite 1.4, mujoco 3.x, '
    "the LIBERO package); LIBERO then downloads its scene assets from the Hugging Face hub on "
    "first use, so the first run needs network access"
)


class LiberoUnavailable(RuntimeError):
    """LIBERO (or its assets) is not installed; the message says what to install."""


def check_libero() -> None:
    """Raise :class:`LiberoUnavailable` unless the LIBERO package and robosuite import."""
    missing = [m for m in ("libero", "robosuite") if importlib.util.find_spec(m) is None]
    if missing:
        raise LiberoUnavailable(
            f"LIBERO evaluation needs {' and '.join(missing)}, which are not installed: {INSTALL}"
        )


def noisy_actions_wrapper():
    """The :class:`NoisyActions` class (gymnasium is imported only when needed)."""
    import gymnasium as gym

    class NoisyActions(gym.vector.VectorActionWrapper):
        """Executes ``clip(a + N(0, sigma^2 I), low, high)`` for every action of a vector env."""

        def __init__(self, env, sigma: float, seed: int):
            check_sigma(sigma)
            super().__init__(env)
            self.sigma = float(sigma)
            self.rng = np.random.default_rng(seed)
            space = env.single_action_space
            self.low, self.high = space.low, space.high

        def actions(self, actions):
            actions = np.asarray(actions, dtype=np.float64)
            if self.sigma > 0:
                actions = actions + self.sigma * self.rng.standard_normal(actions.shape)
            return np.clip(actions, self.low, self.high).astype(np.float32)

    return NoisyActions


def summarise(info: dict, noise_std: float) -> dict:
    """LeRobot's ``eval_policy_all`` result -> SR per task and overall with 95% Wilson CIs."""
    tasks = []
    total = wins = 0
    for item in info.get("per_task", []):
        successes = [bool(s) for s in item["metrics"]["successes"]]
        n, k = len(successes), sum(successes)
        total, wins = total + n, wins + k
        lo, hi = wilson_interval(k, n) if n else (float("nan"), float("nan"))
        tasks.append(
            {"group": item["task_group"], "task_id": item["task_id"], "n": n, "sr": k / n if n
             else float("nan"), "ci95": [lo, hi]}
        )  # fmt: skip
    lo, hi = wilson_interval(wins, total) if total else (float("nan"), float("nan"))
    return {
        "eval/sr": wins / total if total else float("nan"),
        "eval/sr_ci95": [lo, hi],
        "eval/n_episodes": total,
        "noise_std": noise_std,
        "tasks": tasks,
    }


def evaluate_libero(
    checkpoint: str | Path,
    suite: str = "libero_10",
    n_episodes: int = 50,
    noise_std: float = 0.0,
    seed: int = 1000,
    n_envs: int = 1,
    device: str = "cuda",
    out: str | Path | None = None,
) -> dict:
    """SR of the LeRobot policy at ``checkpoint`` on a LIBERO suite, at action noise
    ``noise_std``; written to ``out`` (JSON) when given."""
    check_libero()
    check_sigma(noise_std)
    import torch
    from lerobot.envs.configs import LiberoEnv
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy_all

    from arfm.policies.lerobot import load
    from arfm.train.checkpoint import resolve_checkpoint

    checkpoint = resolve_checkpoint(checkpoint)  # a run folder: its newest checkpoint's policy
    adapter = load(checkpoint, device=device)
    policy = adapter.policy.eval()
    env_cfg = LiberoEnv(task=suite)
    envs = make_env(env_cfg, n_envs=n_envs)
    wrap = noisy_actions_wrapper()
    envs = {
        group: {
            tid: wrap(env, noise_std, seed + 7919 * i) for i, (tid, env) in enumerate(g.items())
        }
        for group, g in envs.items()
    }
    env_pre, env_post = make_env_pre_post_processors(env_cfg, policy.config)
    try:
        with torch.no_grad():
            info = eval_policy_all(
                envs, policy, env_pre, env_post, adapter.preprocessor, adapter.postprocessor,
                n_episodes, start_seed=seed,
            )  # fmt: skip
    finally:
        for group in envs.values():
            for env in group.values():
                env.close()
    results = summarise(info, noise_std) | {"suite": suite, "checkpoint": str(checkpoint)}
    if out is not None:
        atomic_write_text(Path(out), json.dumps(results, indent=2) + "\n")
    return results
