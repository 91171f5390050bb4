"""LIBERO evaluation of a LeRobot policy through LeRobot's own LIBERO environment and
evaluation loop, with the action perturbation of docs/benchmark.md.

LIBERO is not part of arfm's dependencies: it needs ``pip install "lerobot[libero]==0.6.1"``
(robosuite 1.4, mujoco 3.x, the LIBERO package) and downloads its scene assets from the
Hugging Face hub on first use. :func:`check_libero` says so when they are missing.

    results = evaluate_libero("runs/pi0-arfm", suite="libero_10",
                              n_episodes=50, noise_std=0.2, seed=1000)

The policy is a LeRobot pretrained folder (what ``arfm train --policy.type lerobot:...`` and
``lerobot-train`` save); it runs through LeRobot's ``eval_policy_all`` unchanged. What arfm adds
is in :func:`perturb`, around each sub-environment of LeRobot's vector environments:

- the action noise: every executed action gets N(0, sigma^2) per dimension and is clipped to the
  action space's bounds, the noise drawn from the episode's own stream (seeded by the episode's
  seed and its task), so every checkpoint meets the same perturbations at the same sigma,
  whatever the lengths of the episodes before, and the sigmas share their standard normals;
- LeRobot's ``FreezeAfterEpisodeEnd``, which LeRobot applies only to asynchronous environments:
  without it a sub-environment that finishes first is reset by the vector environment on the
  next step, and each such reset moves LIBERO's initial-state index on, so with ``n_envs`` > 1
  which initial states were evaluated would depend on which episodes succeeded. With it,
  episode e of a task starts from LIBERO's initial state e (its seed: ``seed + e``).

The policy's own sampling noise is seeded from ``seed`` before each evaluation.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from arfm.envs.noise import check_sigma
from arfm.eval.metrics import wilson_interval
from arfm.io import atomic_write_text, read_json_object

INSTALL = (
    'pip install "lerobot[libero]==0.6.1" into arfm\'s environment (robosuite 1.4, mujoco 3.x, '
    "the LIBERO package); LIBERO then downloads its scene assets from the Hugging Face hub on "
    "first use, so the first run needs network access"
)
INIT_STATES = 50
"""Initial states LIBERO ships per task: a task evaluated with more episodes repeats them."""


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

    class NoisyActions(gym.ActionWrapper):
        """Executes ``clip(a + N(0, sigma^2 I), low, high)`` in one sub-environment, the noise
        from a stream seeded at each seeded reset by (the episode's seed, ``salt``)."""

        def __init__(self, env, sigma: float, salt: int):
            check_sigma(sigma)
            super().__init__(env)
            self.sigma = float(sigma)
            self.salt = int(salt)
            self.rng = np.random.default_rng([0, self.salt])
            self.low, self.high = env.action_space.low, env.action_space.high

        def reset(self, *, seed=None, options=None):
            if seed is not None:  # a new episode (the vector env's autoreset passes none)
                self.rng = np.random.default_rng([int(seed), self.salt])
            return self.env.reset(seed=seed, options=options)

        def action(self, action):
            action = np.asarray(action, dtype=np.float64)
            if self.sigma > 0:
                action = action + self.sigma * self.rng.standard_normal(action.shape)
            return np.clip(action, self.low, self.high).astype(np.float32)

    return NoisyActions


def perturb(vector_env, sigma: float, salt: int):
    """Wrap every sub-environment of LeRobot's synchronous vector environment ``vector_env``
    (in place; returned): the action noise around LeRobot's ``FreezeAfterEpisodeEnd``."""
    import gymnasium as gym
    from lerobot.envs.utils import FreezeAfterEpisodeEnd

    if not isinstance(vector_env, gym.vector.SyncVectorEnv):
        raise TypeError(
            f"expected LeRobot's SyncVectorEnv (make_env with use_async_envs=False), got "
            f"{type(vector_env).__name__}"
        )
    wrap = noisy_actions_wrapper()
    vector_env.envs = [wrap(FreezeAfterEpisodeEnd(env), sigma, salt) for env in vector_env.envs]
    return vector_env


def summarise(info: dict, noise_std: float, seed: int) -> dict:
    """LeRobot's ``eval_policy_all`` result -> SR per task and overall with 95% Wilson CIs, and
    each task's episodes (success, seed) for paired comparisons; a task without episodes has
    SR None."""
    tasks = []
    total = wins = 0
    for item in info.get("per_task", []):
        successes = [bool(s) for s in item["metrics"]["successes"]]
        n, k = len(successes), sum(successes)
        total, wins = total + n, wins + k
        tasks.append(
            {
                "group": item["task_group"],
                "task_id": item["task_id"],
                "n": n,
                "sr": k / n if n else None,
                "ci95": list(wilson_interval(k, n)) if n else None,
                "successes": successes,
                "seeds": [seed + e for e in range(n)],
            }
        )
    return {
        "eval/sr": wins / total if total else None,
        "eval/sr_ci95": list(wilson_interval(wins, total)) if total else None,
        "eval/n_episodes": total,
        "noise_std": noise_std,
        "tasks": tasks,
    }


def settings(
    suite: str, n_episodes: int, seed: int, n_envs: int, n_action_steps: int | None
) -> dict:
    """What decides an evaluation besides its checkpoint and sigma (a result file records it)."""
    return {
        "suite": suite,
        "episodes_per_task": n_episodes,
        "seed": seed,
        "n_envs": n_envs,
        "n_action_steps": n_action_steps,
    }


def check_reusable(path: Path, checkpoint: str, wanted: dict) -> bool:
    """Whether ``path`` holds this evaluation already (True: reuse it); False where there is no
    file; ValueError where it holds one of another checkpoint or other settings."""
    if not path.is_file():
        return False
    from arfm.config import differences

    recorded = read_json_object(path)
    theirs = {"checkpoint": recorded.get("checkpoint"), **(recorded.get("settings") or {})}
    mine = {"checkpoint": checkpoint, **wanted}
    differ = [
        f"{k} {theirs.get(k)!r} there, {mine.get(k)!r} now" for k in differences(theirs, mine)
    ]
    if differ:
        raise ValueError(
            f"{path} holds another evaluation ({'; '.join(differ)}): give another --out, or "
            "move that file away to evaluate again"
        )
    return True


def set_n_action_steps(policy, n_action_steps: int | None) -> int:
    """Execute ``n_action_steps`` actions of each predicted chunk (None: the checkpoint's);
    returns the number used. LeRobot's policies size their action queue from the config at
    ``reset()``, which the evaluation loop calls before every batch of episodes."""
    config = policy.config
    if n_action_steps is not None:
        if not 1 <= n_action_steps <= config.chunk_size:
            raise ValueError(
                f"n_action_steps must be in [1, {config.chunk_size}] (the policy's chunk size), "
                f"got {n_action_steps}"
            )
        config.n_action_steps = n_action_steps
    return int(config.n_action_steps)


def evaluate_libero(
    checkpoint: str | Path,
    suite: str = "libero_10",
    n_episodes: int = 50,
    noise_std: float = 0.0,
    seed: int = 1000,
    n_envs: int = 1,
    device: str = "cuda",
    out: str | Path | None = None,
    n_action_steps: int | None = None,
) -> dict:
    """SR of the LeRobot policy at ``checkpoint`` on a LIBERO suite, at action noise
    ``noise_std``; written to ``out`` (JSON) when given."""
    check_libero()
    check_sigma(noise_std)
    if not 1 <= n_episodes <= INIT_STATES:
        raise ValueError(
            f"episodes per task must be in [1, {INIT_STATES}] (LIBERO's initial states per task; "
            f"more would repeat them), got {n_episodes}"
        )
    import torch
    from lerobot.envs.configs import LiberoEnv
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy_all

    from arfm.policies.lerobot import load
    from arfm.train.checkpoint import resolve_checkpoint

    checkpoint = resolve_checkpoint(checkpoint)  # a run folder: its newest checkpoint's policy
    adapter = load(checkpoint, device=device)
    policy = adapter.policy.eval()
    executed = set_n_action_steps(policy, n_action_steps)
    env_cfg = LiberoEnv(task=suite)
    envs = make_env(env_cfg, n_envs=n_envs, use_async_envs=False)
    envs = {
        group: {tid: perturb(env, noise_std, salt=int(tid)) for tid, env in g.items()}
        for group, g in envs.items()
    }
    env_pre, env_post = make_env_pre_post_processors(env_cfg, policy.config)
    torch.manual_seed(seed)  # the policy's sampling noise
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
    results = summarise(info, noise_std, seed) | {
        "suite": suite,
        "checkpoint": str(checkpoint),
        "settings": settings(suite, n_episodes, seed, n_envs, n_action_steps),
        "n_action_steps_executed": executed,
    }
    if out is not None:
        atomic_write_text(Path(out), json.dumps(results, indent=2) + "\n")
    return results
