"""Meta-World benchmark measurements: speed, expert quality per corruption profile, lengths.

    .venv/bin/python benchmarks/envs.py speed    [--suite mt10] [--episodes_per_task 10] [--workers 2]
    .venv/bin/python benchmarks/envs.py profiles [--suites long,goal,object,mt10] [--episodes 10]
    .venv/bin/python benchmarks/envs.py lengths  [--episodes 20]

speed     1. ``collect`` frames/s with both 64 px cameras and state-only (``images=False``), the
             whole pipeline including the LeRobotDataset writing;
          2. evaluation env-steps/s of the runner with a trivial (zero-action) policy against
             plain ``MetaWorldEnv`` episode loops (reset + steps) on the same tasks, in one run:
             the ratio is the runner's overhead (batching, noise, observations, bookkeeping).
profiles  success rate and mean episode length of the scripted expert under each corruption
          profile, per task and per suite (the table of docs/benchmark.md; the ranks in arfm.envs.profiles).
lengths   the clean expert's mean successful episode length per task on the collection seeds of
          base seed 0, as the CLEAN_EXPERT_MEAN_LENGTH dict of arfm.envs.suites.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import arfm.envs  # noqa: F401  (MUJOCO_GL before MuJoCo loads)
from arfm.envs.collect import CollectConfig, EpisodeJob, EpisodePlayer, collect
from arfm.envs.profiles import CORRUPTION_PROFILES
from arfm.envs.seeds import collection_state_seed
from arfm.envs.suites import INSTRUCTIONS, MAX_STEPS, SUITES


def _collect_rate(suite: str, episodes: int, workers: int, image_size: int, images: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        config = CollectConfig(
            suite=suite,
            out=str(Path(tmp) / "ds"),
            episodes_per_task=episodes,
            workers=workers,
            image_size=image_size,
            images=images,
            progress=False,
        )
        started = time.perf_counter()
        out = collect(config)
        wall = time.perf_counter() - started
        meta = json.loads((out / "meta" / "arfm_collection.json").read_text())
    return {"frames": meta["total_frames"], "seconds": wall, "fps": meta["total_frames"] / wall}


class _Zero:
    """The trivial policy: zero-action chunks of length H, no cameras."""

    observation_keys = frozenset()

    def __init__(self, horizon: int) -> None:
        self.horizon = horizon

    def reset(self, n_envs: int) -> None:
        del n_envs

    def select_actions(self, obs):
        return np.zeros((len(obs["task"]), self.horizon, 4), dtype=np.float32)


def _raw_rates(tasks: tuple[str, ...], episodes: int, steps: int) -> tuple[float, float]:
    """env-steps/s of plain ``MetaWorldEnv`` loops with zero actions on one environment per
    task: (steps only, episodes = reset + steps)."""
    from arfm.envs.env import MetaWorldEnv

    total, step_seconds, episode_seconds = 0, 0.0, 0.0
    zero = np.zeros(4, dtype=np.float32)
    for task in tasks:
        env = MetaWorldEnv(task, max_steps=steps)
        for e in range(episodes):
            started = time.perf_counter()
            env.reset(2 * e + 1)
            stepping = time.perf_counter()
            for _ in range(steps):
                env.step(zero)
            done = time.perf_counter()
            step_seconds += done - stepping
            episode_seconds += done - started
            total += steps
        env.close()
    return total / step_seconds, total / episode_seconds


def speed(args: argparse.Namespace) -> None:
    if "collect" in args.parts:
        _collect_speed(args)
    if "eval" in args.parts:
        _eval_speed(args)


def _collect_speed(args: argparse.Namespace) -> None:
    print(f"collect {args.suite}, {args.episodes_per_task} episodes/task, {args.workers} workers")
    for images in (True, False):
        r = _collect_rate(args.suite, args.episodes_per_task, args.workers, 64, images)
        label = "2 cameras 64 px" if images else "state only"
        print(
            f"  {label:<16} {r['frames']:>7} frames {r['seconds']:>7.1f} s {r['fps']:>8.0f} frames/s"
        )


def _eval_speed(args: argparse.Namespace) -> None:
    from arfm.eval.config import RunnerConfig
    from arfm.eval.runner import Runner, default_n_envs

    tasks = SUITES[args.suite].tasks
    config = RunnerConfig(suite=args.suite, episodes_per_task=args.eval_episodes, max_steps=150)
    print(f"evaluate {args.suite}, {args.eval_episodes} episodes/task x 150 steps, zero policy")
    with Runner(config) as runner:
        runner.run(_Zero(1))  # builds the environments
        rates = {}
        for horizon in (1, 10):
            result = runner.run(_Zero(horizon))
            rates[horizon] = result["eval/env_steps"] / result["eval/seconds"]
    steps_only, with_resets = _raw_rates(tasks, 3, 150)
    print(f"  raw env.step only           {steps_only:>6.0f} env-steps/s")
    print(f"  raw episodes (reset+steps)  {with_resets:>6.0f} env-steps/s  (the baseline)")
    n_envs = config.n_envs or default_n_envs(tasks)
    for horizon, rate in rates.items():
        print(
            f"  runner, chunks of {horizon:<2}        {rate:>6.0f} env-steps/s  ratio "
            f"{rate / with_resets:.2f} ({n_envs} envs, one policy call per chunk)"
        )


_player: EpisodePlayer | None = None


def _init_player() -> None:
    global _player
    _player = EpisodePlayer()


def _play(job: EpisodeJob) -> tuple[str, int, bool, int]:
    assert _player is not None
    record = _player(job)
    return job.task, job.profile_index, bool(record["success"]), len(record["arrays"]["action"])


def _jobs(
    tasks: list[str], profiles: list[int], episodes: int, max_steps: int | None = None
) -> list[EpisodeJob]:
    return [
        EpisodeJob(
            episode_index=0,
            task=task,
            task_index=0,
            task_episode=e,
            state_seed=collection_state_seed(0, e),
            profile_index=p,
            seed=0,
            image_size=64,
            max_steps=max_steps or MAX_STEPS[task],
            image_keys=(),
        )
        for task in tasks
        for p in profiles
        for e in range(episodes)
    ]


def _run(jobs: list[EpisodeJob], workers: int) -> list[tuple[str, int, bool, int]]:
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_player) as pool:
        return list(pool.map(_play, jobs, chunksize=4))


def profiles(args: argparse.Namespace) -> None:
    suites = [s.strip() for s in args.suites.split(",")]
    tasks = list(dict.fromkeys(t for s in suites for t in SUITES[s].tasks))
    indices = list(range(len(CORRUPTION_PROFILES)))
    results = _run(_jobs(tasks, indices, args.episodes), args.workers)
    names = [p.name for p in CORRUPTION_PROFILES]
    for suite in suites:
        print(f"\n{suite}: success rate / mean episode length ({args.episodes} episodes each)")
        print("| task | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 1) + "|")
        for task in [*SUITES[suite].tasks, "suite mean"]:
            cells = []
            for i in indices:
                rows = [
                    r
                    for r in results
                    if r[1] == i
                    and (r[0] == task or (task == "suite mean" and r[0] in SUITES[suite].tasks))
                ]
                sr = np.mean([r[2] for r in rows])
                length = np.mean([r[3] for r in rows])
                cells.append(f"{sr:.2f} / {length:.0f}")
            print(f"| {task} | " + " | ".join(cells) + " |")
    print("\nall tasks above: success rate per profile")
    for i in indices:
        rows = [r for r in results if r[1] == i]
        print(f"  {names[i]:<15} {np.mean([r[2] for r in rows]):.2f}")


def lengths(args: argparse.Namespace) -> None:
    tasks = sorted(INSTRUCTIONS)
    # Meta-World's own limit, so that the table does not depend on the limits derived from it.
    results = _run(_jobs(tasks, [0], args.episodes, max_steps=500), args.workers)
    table = {}
    for task in tasks:
        ok = [r[3] for r in results if r[0] == task and r[2]]
        sr = np.mean([r[2] for r in results if r[0] == task])
        table[task] = round(float(np.mean(ok)), 1) if ok else None
        print(f"{task:<30} success {sr:.2f}  mean successful length {table[task]}")
    print(json.dumps(table, indent=4))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("speed")
    p.add_argument("--suite", default="mt10")
    p.add_argument("--episodes_per_task", type=int, default=10)
    p.add_argument("--eval_episodes", type=int, default=10)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--parts", default="collect,eval", help="which measurements: collect,eval")
    p.set_defaults(run=speed)
    p = sub.add_parser("profiles")
    p.add_argument("--suites", default="long,goal,object,mt10,tiny")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--workers", type=int, default=2)
    p.set_defaults(run=profiles)
    p = sub.add_parser("lengths")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.set_defaults(run=lengths)
    args = parser.parse_args()
    args.run(args)


if __name__ == "__main__":
    main()
