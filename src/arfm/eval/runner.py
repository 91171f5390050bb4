"""The evaluation runner: ``Runner(config).run(policy) -> dict`` (docs/benchmark.md).

Episode e of task i (e < episodes_per_task) starts from the initial state of
:func:`arfm.envs.seeds.evaluation_state_seed` (seed, e): the same fixed states for every policy
and every noise level, never those of a demonstration. Episodes run in batches of ``n_envs``
environments (see :func:`schedule`: tasks mixed, each environment slot keeping its task); a
batch steps together, with one batched ``select_actions`` call per action chunk, of which the
first ``n_action_steps`` actions are executed. Every executed action
gets N(0, sigma^2) noise per dimension and is clipped to [-1, 1]; the noise of episode e of a
task is its own stream (:func:`arfm.envs.seeds.noise_rng`), the same in any suite or task subset
and shared across sigmas (common random numbers, so SR differences between noise levels are not
drowned in sampling noise). An episode succeeds if Meta-World reports success
within the task's step limit; it stops at the first success.

Results (``run``'s dict; metric keys are namespaced):

- ``eval/sr``, ``eval/sr_ci95`` ([low, high], 95% Wilson), ``eval/n_episodes``,
  ``eval/mean_length`` over all episodes of the suite (tasks have equal episode counts, so
  ``eval/sr`` is also the mean of the per-task SRs; the interval treats the pooled episodes as
  one binomial sample);
- ``eval/tasks``: per task ``sr``, ``sr_ci95``, ``n_episodes``, ``mean_length``, and per episode
  ``successes``, ``lengths``, ``state_seeds``;
- ``eval/noise_std``, ``eval/videos`` (mp4 paths), ``eval/env_steps``, ``eval/policy_calls``,
  ``eval/seconds``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from arfm.envs.observation import IMAGE_KEYS, OBSERVATION_KEYS, TASK_KEY
from arfm.envs.seeds import evaluation_state_seed
from arfm.envs.suites import INSTRUCTIONS, MAX_STEPS, resolve_tasks
from arfm.eval.config import RunnerConfig
from arfm.eval.metrics import wilson_interval
from arfm.eval.pool import EnvPool, EpisodeSpec, SlotStep
from arfm.eval.protocol import as_action_chunks, check_policy


class Runner:
    """Evaluates policies on a suite (see the module docstring). Holds its environments between
    runs (e.g. one run per noise level); ``close()`` or use it as a context manager."""

    def __init__(self, config: RunnerConfig) -> None:
        self.config = config
        self.tasks = resolve_tasks(config.suite, config.tasks)
        self._pool: EnvPool | None = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def run(self, policy: Any, *, noise_std: float | None = None) -> dict[str, Any]:
        """Play every episode with ``policy`` (see arfm.eval.protocol); the results dict.

        ``noise_std`` overrides the configured sigma for this run.
        """
        cfg = self.config if noise_std is None else replace(self.config, noise_std=noise_std)
        wanted = check_policy(policy)
        image_keys = tuple(k for k in IMAGE_KEYS if k in wanted)
        if self._pool is None:
            self._pool = EnvPool(cfg.image_size, cfg.video_size, cfg.workers)
        specs = [
            EpisodeSpec(
                task=task,
                task_index=i,
                episode=e,
                state_seed=evaluation_state_seed(cfg.seed, e),
                seed=cfg.seed,
                sigma=cfg.noise_std,
                max_steps=cfg.max_steps or MAX_STEPS[task],
                record_video=e < cfg.video_episodes,
            )
            for i, task in enumerate(self.tasks)
            for e in range(cfg.episodes_per_task)
        ]
        started = time.perf_counter()
        outcomes: dict[tuple[int, int], SlotStep] = {}
        videos: list[str] = []
        counters = {"env_steps": 0, "policy_calls": 0}
        for batch in schedule(specs, len(self.tasks), cfg.n_envs or default_n_envs(self.tasks)):
            finals = self._run_batch(policy, batch, image_keys, cfg, counters)
            for (_, spec), final in zip(batch, finals, strict=True):
                outcomes[(spec.task_index, spec.episode)] = final
                if final.video is not None:
                    videos.append(_write_video(cfg, spec, final))
        return _results(cfg, self.tasks, specs, outcomes, videos, counters, started)

    def _run_batch(
        self,
        policy: Any,
        batch: list[tuple[int, EpisodeSpec]],
        image_keys: tuple[str, ...],
        cfg: RunnerConfig,
        counters: dict[str, int],
    ) -> list[SlotStep]:
        """Play one batch of (slot, episode) to the end; the final step of each, in order."""
        assert self._pool is not None
        n = len(batch)
        slots = [slot for slot, _ in batch]
        first_obs = self._pool.reset(dict(batch), image_keys)
        obs = [first_obs[slot] for slot in slots]
        tasks = [INSTRUCTIONS[spec.task] for _, spec in batch]
        final: list[SlotStep | None] = [None] * n
        n_action_steps = cfg.n_action_steps or getattr(policy, "n_action_steps", None)
        policy.reset(n)
        while any(f is None for f in final):
            batch_obs: dict[str, Any] = {
                key: np.stack([o[key] for o in obs]) for key in obs[0] if key in OBSERVATION_KEYS
            }
            batch_obs[TASK_KEY] = list(tasks)
            chunks = as_action_chunks(policy.select_actions(batch_obs), n)
            counters["policy_calls"] += 1
            horizon = chunks.shape[1]
            executed = min(n_action_steps or horizon, horizon)
            for j in range(executed):
                active = [i for i in range(n) if final[i] is None]
                if not active:
                    break
                last = j == executed - 1
                actions = {slots[i]: chunks[i, j] for i in active}
                steps = self._pool.step(actions, image_keys, last)
                counters["env_steps"] += len(active)
                for i in active:
                    step = steps[slots[i]]
                    if step.done:
                        final[i] = step
                    elif step.obs is not None:
                        obs[i] = step.obs
        return [f for f in final if f is not None]


def default_n_envs(tasks: tuple[str, ...]) -> int:
    """A multiple of the task count near 10, so every environment slot keeps one task."""
    return len(tasks) * max(1, 10 // len(tasks))


def schedule(
    specs: list[EpisodeSpec], n_tasks: int, n_envs: int
) -> list[list[tuple[int, EpisodeSpec]]]:
    """Batches of (slot, episode): a pure function of the configuration.

    With n_envs >= n_tasks, slot s serves only task s % n_tasks (a task's episodes are dealt
    round-robin over its slots), so a slot never rebuilds its environment, in this run or the
    next; with fewer slots than tasks, slot s serves tasks s, s + n_envs, ... in turn. Batch b
    holds the b-th episode of every slot that has one, in slot order. When n_envs is a multiple
    of the task count every batch is full (but the last ones when episodes do not divide).
    """
    queues: list[list[EpisodeSpec]] = [[] for _ in range(n_envs)]
    for t in range(n_tasks):
        own = [s for s in range(n_envs) if s % n_tasks == t] or [t % n_envs]
        episodes = [spec for spec in specs if spec.task_index == t]
        for k, spec in enumerate(episodes):
            queues[own[k % len(own)]].append(spec)
    depth = max(len(q) for q in queues)
    return [
        [(slot, queue[b]) for slot, queue in enumerate(queues) if b < len(queue)]
        for b in range(depth)
    ]


def _results(
    cfg: RunnerConfig,
    tasks: tuple[str, ...],
    specs: list[EpisodeSpec],
    outcomes: dict[tuple[int, int], SlotStep],
    videos: list[str],
    counters: dict[str, int],
    started: float,
) -> dict[str, Any]:
    per_task: dict[str, Any] = {}
    for i, task in enumerate(tasks):
        runs = [outcomes[(i, e)] for e in range(cfg.episodes_per_task)]
        successes = [r.success for r in runs]
        lengths = [r.length for r in runs]
        per_task[task] = {
            "sr": float(np.mean(successes)),
            "sr_ci95": list(wilson_interval(sum(successes), len(successes))),
            "n_episodes": len(runs),
            "mean_length": float(np.mean(lengths)),
            "successes": successes,
            "lengths": lengths,
            "state_seeds": [s.state_seed for s in specs if s.task_index == i],
        }
    all_successes = [s for t in per_task.values() for s in t["successes"]]
    all_lengths = [n for t in per_task.values() for n in t["lengths"]]
    return {
        "eval/sr": float(np.mean(all_successes)),
        "eval/sr_ci95": list(wilson_interval(sum(all_successes), len(all_successes))),
        "eval/n_episodes": len(all_successes),
        "eval/mean_length": float(np.mean(all_lengths)),
        "eval/noise_std": cfg.noise_std,
        "eval/tasks": per_task,
        "eval/videos": videos,
        "eval/env_steps": counters["env_steps"],
        "eval/policy_calls": counters["policy_calls"],
        "eval/seconds": round(time.perf_counter() - started, 3),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
    }


def flat_metrics(results: dict[str, Any]) -> dict[str, float]:
    """The scalar metrics of a results dict, per task as ``eval/sr/<task>``, for loggers."""
    out = {
        "eval/sr": results["eval/sr"],
        "eval/sr_ci95_low": results["eval/sr_ci95"][0],
        "eval/sr_ci95_high": results["eval/sr_ci95"][1],
        "eval/mean_length": results["eval/mean_length"],
    }
    for task, r in results["eval/tasks"].items():
        out[f"eval/sr/{task}"] = r["sr"]
        out[f"eval/mean_length/{task}"] = r["mean_length"]
    return out


def _write_video(cfg: RunnerConfig, spec: EpisodeSpec, final: SlotStep) -> str:
    """Write an episode's frames [T, V, V, 3] as an H.264 mp4 in real time (the control rate);
    its path."""
    import av

    assert cfg.video_dir is not None and final.video is not None
    directory = Path(cfg.video_dir)
    directory.mkdir(parents=True, exist_ok=True)
    outcome = "success" if final.success else "failure"
    sigma = f"{cfg.noise_std:g}".replace(".", "p")
    path = directory / f"{spec.task}_noise{sigma}_ep{spec.episode:03d}_{outcome}.mp4"
    frames = final.video
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264", rate=final.fps)
        stream.width, stream.height = frames.shape[2], frames.shape[1]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return str(path)
