"""``arfm collect``: quality-diverse scripted demonstrations written as a LeRobotDataset v3.0.

For each task of a suite, ``episodes_per_task`` episodes are played by the scripted expert under
a corruption profile (:mod:`arfm.envs.experts`), assigned round-robin with a per-task offset:

    profile of episode e of task t = profiles[(e + TASK_IDS[t] + seed) % len(profiles)]

so every task gets a balanced mix, tasks start at different profiles, the first k episodes of a
task (few-shot subsets) are mixed too, and a task's episodes are the same in any suite or subset
collected with the same profiles and seed. An episode ends at the first success (its last frame has ``next.success``) or at the
task's step limit; failed episodes are kept. Initial states come from
:func:`arfm.envs.seeds.collection_state_seed`, disjoint from the evaluation states.

Dataset layout (one frame per environment step, at the control rate fps = 1 / (frame_skip x
timestep) = 80 Hz):

========================================  ============  =====================================
feature                                   dtype, shape  content
========================================  ============  =====================================
``observation.images.corner``             image [S,S,3] corner camera, turned 180° (upright)
``observation.images.gripperPOV``         image [S,S,3] gripper camera
``observation.state``                     float32 [4]   hand xyz + gripper opening
``observation.joints``                    float32 [7]   arm joint positions right_j0..6
``observation.environment_state``         float32 [39]  Meta-World observation
``action``                                float32 [4]   executed action (corrupted, clipped)
``next.reward``                           float32 [1]   Meta-World's dense reward of the step
``next.done``                             bool [1]      last frame of the episode
``next.success``                          bool [1]      Meta-World success after the step
``corruption_profile``                    int64 [1]     index into CORRUPTION_PROFILES
========================================  ============  =====================================

plus LeRobot's own columns (timestamp, frame_index, episode_index, index, task_index), with the
task instruction as the frame's task. ``video=True`` stores the cameras as AV1 videos instead of
PNGs; ``images=False`` leaves them out (a state-only dataset for the low-dimensional mode).
``meta/arfm_collection.json`` describes the collection (suite, tasks, profiles, seeds, image
size, fps, one record per episode).

Episodes are simulated and rendered in ``workers`` spawned processes (EGL contexts do not
survive ``fork``) and written in episode order by the main process, so the dataset does not
depend on the number of workers. Everything is written to a hidden sibling directory that is
renamed to ``out`` only once the dataset is finalized: an interrupted run leaves no directory
that looks like a complete dataset.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import shutil
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arfm.data.episodes import COLLECTION_FILE
from arfm.envs.observation import (
    ACTION_DIM,
    ACTION_NAMES,
    ARM_JOINTS,
    CAMERAS,
    ENV_STATE_DIM,
    ENV_STATE_KEY,
    IMAGE_KEYS,
    JOINTS_DIM,
    JOINTS_KEY,
    STATE_DIM,
    STATE_KEY,
    STATE_NAMES,
    check_image_size,
)
from arfm.envs.profiles import CORRUPTION_PROFILES, profile_indices
from arfm.envs.seeds import MAX_EPISODES, collection_state_seed, corruption_rng
from arfm.envs.suites import INSTRUCTIONS, MAX_STEPS, TASK_IDS, get_suite, resolve_tasks
from arfm.io import check_writable
from arfm.locks import OutputLock
from arfm.threads import claim

ACTION_KEY = "action"
REWARD_KEY = "next.reward"
DONE_KEY = "next.done"
SUCCESS_KEY = "next.success"
PROFILE_KEY = "corruption_profile"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class CollectConfig:
    """What ``arfm collect`` records and where."""

    suite: str
    """Suite of tasks to collect (a key of arfm.envs.SUITES)."""
    out: str
    """Dataset directory to create; must not exist or be empty unless overwrite is set."""
    episodes_per_task: int = 10
    """Demonstrations per task (successful and failed are all kept)."""
    tasks: tuple[str, ...] | None = None
    """Subset of the suite's tasks to collect; None collects all of them."""
    profiles: tuple[str, ...] | None = None
    """Corruption profiles to cycle through (names); None uses every profile."""
    image_size: int = 64
    """Side S of the square camera images [S, S, 3]."""
    workers: int = 2
    """Simulation processes; 1 runs in this process."""
    seed: int = 0
    """Base seed of initial states and corruption (collection seeds are disjoint from eval)."""
    overwrite: bool = False
    """Replace an existing non-empty output directory."""
    video: bool = False
    """Store cameras as AV1 videos instead of PNG images in the parquet files."""
    images: bool = True
    """Record the two cameras; False writes a state-only dataset (no image features)."""
    max_steps: int | None = None
    """Step limit of every episode; None uses each task's own limit (arfm.envs.suites.MAX_STEPS)."""
    repo_id: str | None = None
    """LeRobot repo id recorded in the dataset; None gives arfm/metaworld-<suite>."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        get_suite(self.suite)
        resolve_tasks(self.suite, self.tasks)
        profile_indices(self.profiles)
        _check_int("episodes_per_task", self.episodes_per_task, 1, MAX_EPISODES)
        _check_int("workers", self.workers, 1, 256)
        _check_int("seed", self.seed, 0, 2**31 - 1)
        if self.max_steps is not None:
            _check_int("max_steps", self.max_steps, 1, 100_000)
        check_image_size(self.image_size)
        if not self.out:
            raise ValueError("out (the dataset directory) must be given")
        if self.video and not self.images:
            raise ValueError("video stores the cameras as videos; it cannot go with images=False")

    @property
    def repo(self) -> str:
        return self.repo_id or f"arfm/metaworld-{self.suite}"


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class EpisodeJob:
    """Everything a worker needs to play one demonstration."""

    episode_index: int
    task: str
    task_index: int
    task_episode: int
    state_seed: int
    profile_index: int
    seed: int
    image_size: int
    max_steps: int
    image_keys: tuple[str, ...]


def plan_episodes(config: CollectConfig) -> list[EpisodeJob]:
    """The collection's episodes in dataset order (task-major), with seeds and profiles."""
    tasks = resolve_tasks(config.suite, config.tasks)
    profiles = profile_indices(config.profiles)
    jobs = []
    for task_index, task in enumerate(tasks):
        for e in range(config.episodes_per_task):
            jobs.append(
                EpisodeJob(
                    episode_index=len(jobs),
                    task=task,
                    task_index=task_index,
                    task_episode=e,
                    state_seed=collection_state_seed(config.seed, e),
                    profile_index=profiles[(e + TASK_IDS[task] + config.seed) % len(profiles)],
                    seed=config.seed,
                    image_size=config.image_size,
                    max_steps=config.max_steps or MAX_STEPS[task],
                    image_keys=IMAGE_KEYS if config.images else (),
                )
            )
    return jobs


def dataset_features(image_size: int, video: bool = False, images: bool = True) -> dict[str, dict]:
    """The LeRobot feature spec of a collection (see the module docstring)."""
    image = {
        "dtype": "video" if video else "image",
        "shape": (image_size, image_size, 3),
        "names": ["height", "width", "channels"],
    }
    scalar = {"shape": (1,), "names": None}
    return {
        **{key: dict(image) for key in (IMAGE_KEYS if images else ())},
        STATE_KEY: {"dtype": "float32", "shape": (STATE_DIM,), "names": list(STATE_NAMES)},
        JOINTS_KEY: {"dtype": "float32", "shape": (JOINTS_DIM,), "names": list(ARM_JOINTS)},
        ENV_STATE_KEY: {"dtype": "float32", "shape": (ENV_STATE_DIM,), "names": None},
        ACTION_KEY: {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)},
        REWARD_KEY: {"dtype": "float32", **scalar},
        DONE_KEY: {"dtype": "bool", **scalar},
        SUCCESS_KEY: {"dtype": "bool", **scalar},
        PROFILE_KEY: {"dtype": "int64", **scalar},
    }


class EpisodePlayer:
    """Plays demonstrations, keeping one environment that is rebuilt when the task changes
    (jobs come task-major, so a worker builds few)."""

    def __init__(self) -> None:
        self._env: Any = None
        self._settings: tuple[str, int, int] | None = None

    def __call__(self, job: EpisodeJob) -> dict[str, Any]:
        """Simulate and render one demonstration: per-frame arrays with a time axis [T, ...]."""
        from arfm.envs.env import MetaWorldEnv
        from arfm.envs.experts import CorruptedExpert

        settings = (job.task, job.image_size, job.max_steps)
        if self._env is None or self._settings != settings:
            self.close()
            self._env = MetaWorldEnv(job.task, image_size=job.image_size, max_steps=job.max_steps)
            self._settings = settings
        env = self._env
        policy = CorruptedExpert(
            job.task,
            CORRUPTION_PROFILES[job.profile_index],
            corruption_rng(job.seed, job.task, job.task_episode),
        )
        obs = env.reset(job.state_seed)
        frames: dict[str, list] = {key: [] for key in (*job.image_keys, STATE_KEY, JOINTS_KEY)}
        frames.update({ENV_STATE_KEY: [], ACTION_KEY: [], REWARD_KEY: [], SUCCESS_KEY: []})
        while True:
            for key, value in env.observation(job.image_keys).items():
                frames[key].append(value)
            step = env.step(policy.act(obs))
            obs = step.obs
            frames[ACTION_KEY].append(step.action)
            frames[REWARD_KEY].append(step.reward)
            frames[SUCCESS_KEY].append(step.success)
            if step.success or step.truncated:
                break
        arrays = {key: np.stack(values) for key, values in frames.items()}
        arrays[REWARD_KEY] = arrays[REWARD_KEY].astype(np.float32)
        return {"job": job, "fps": env.fps, "arrays": arrays, "success": step.success}

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


_worker_player: EpisodePlayer | None = None


def _init_worker() -> None:
    global _worker_player
    from arfm.threads import worker_threads

    worker_threads()
    _worker_player = EpisodePlayer()


def _play_in_worker(job: EpisodeJob) -> dict[str, Any]:
    assert _worker_player is not None, "worker not initialised"
    return _worker_player(job)


def _episode_frames(record: dict[str, Any], instruction: str) -> list[dict[str, Any]]:
    """The add_frame dicts of one played episode."""
    arrays = record["arrays"]
    length = len(arrays[ACTION_KEY])
    done = np.zeros(length, dtype=bool)
    done[-1] = True
    profile = np.int64(record["job"].profile_index)
    frames = []
    for t in range(length):
        frame = {key: arrays[key][t] for key in (*record["job"].image_keys, STATE_KEY, JOINTS_KEY)}
        frame[ENV_STATE_KEY] = arrays[ENV_STATE_KEY][t]
        frame[ACTION_KEY] = arrays[ACTION_KEY][t]
        frame[REWARD_KEY] = arrays[REWARD_KEY][t : t + 1]
        frame[DONE_KEY] = done[t : t + 1]
        frame[SUCCESS_KEY] = arrays[SUCCESS_KEY][t : t + 1]
        frame[PROFILE_KEY] = np.array([profile], dtype=np.int64)
        frame["task"] = instruction
        frames.append(frame)
    return frames


def ordered_map[T, R](
    pool: ProcessPoolExecutor, fn: Callable[[T], R], items: Iterable[T], window: int
) -> Iterator[R]:
    """``map(fn, items)`` on ``pool``, in order, with at most ``window`` items in flight, so
    finished episodes never pile up in memory faster than they are written."""
    pending: deque = deque()
    for item in items:
        pending.append(pool.submit(fn, item))
        if len(pending) >= window:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def check_destination(out: Path, overwrite: bool) -> None:
    """Refuse a destination that is a file, or a non-empty directory without ``overwrite``."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise FileExistsError(f"{out} exists and is not a directory; choose another --out")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(
            f"{out} exists and is not empty; pass --overwrite to replace it, "
            "or choose another --out"
        )


def _remove_empty_tree(root: Path) -> None:
    """Remove ``root`` if it holds directories only: LeRobot leaves its emptied staging folders
    for PNG frames behind."""
    if root.is_dir() and not any(p.is_file() for p in root.rglob("*")):
        shutil.rmtree(root)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Move the finished dataset ``tmp`` to ``out``, replacing what is there."""
    if out.is_dir() and not any(out.iterdir()):
        out.rmdir()
    if out.exists():
        old = out.parent / f".{out.name}.replaced-{os.getpid()}"
        os.rename(out, old)
        os.rename(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, out)


def collect(config: CollectConfig) -> Path:
    """Play and record the collection described by ``config``; the dataset directory.

    One collection per destination at a time (a lock beside it, :mod:`arfm.locks`); holding it,
    the unfinished folders of earlier collections that were killed are removed first.
    """
    out = Path(config.out).expanduser().absolute()
    check_destination(out, config.overwrite)
    check_writable(out.parent, "the dataset")
    with OutputLock(out, "arfm collect", file=True):
        for stale in out.parent.glob(f".{out.name}.incomplete-*"):
            shutil.rmtree(stale, ignore_errors=True)
        return _collect(config, out)


def _collect(config: CollectConfig, out: Path) -> Path:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    tmp = out.parent / f".{out.name}.incomplete-{os.getpid()}"
    jobs = plan_episodes(config)
    tasks = resolve_tasks(config.suite, config.tasks)
    # The `datasets` library draws a progress bar for every episode LeRobot writes.
    bars_were_enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    started = time.perf_counter()
    episodes: list[dict[str, Any]] = []
    dataset = None
    frames_total = 0
    pool = None
    local_player = None
    try:
        if config.workers > 1:
            claim(config.workers)  # a training started beside it leaves these cores alone
            pool = ProcessPoolExecutor(
                config.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
            )
            records = ordered_map(pool, _play_in_worker, jobs, window=2 * config.workers)
        else:
            local_player = EpisodePlayer()
            records = map(local_player, jobs)
        bar = tqdm(
            records,
            total=len(jobs),
            unit="ep",
            desc=f"collect {config.suite}",
            disable=not config.progress,
        )
        fps = None
        for record in bar:
            job: EpisodeJob = record["job"]
            if dataset is None:
                fps = record["fps"]
                dataset = LeRobotDataset.create(
                    repo_id=config.repo,
                    fps=fps,
                    features=dataset_features(config.image_size, config.video, config.images),
                    root=tmp,
                    robot_type="sawyer",
                    use_videos=config.video,
                    # Named, so LeRobot does not probe torchcodec (it cannot load without system
                    # FFmpeg and logs a page of tracebacks before falling back to PyAV).
                    video_backend="pyav",
                )
            if record["fps"] != fps:
                raise RuntimeError(f"task {job.task} runs at {record['fps']} Hz, not {fps} Hz")
            for frame in _episode_frames(record, INSTRUCTIONS[job.task]):
                dataset.add_frame(frame)
            dataset.save_episode(parallel_encoding=False)
            episodes.append(_episode_summary(record))
            frames_total += episodes[-1]["length"]
            elapsed = time.perf_counter() - started
            bar.set_postfix(frames_per_s=f"{frames_total / elapsed:.0f}")
        bar.close()
        dataset.finalize()
        _remove_empty_tree(tmp / "images")
        elapsed = time.perf_counter() - started
        meta = collection_metadata(config, tasks, fps, episodes, elapsed)
        (tmp / COLLECTION_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        _swap_into_place(tmp, out)
    except BaseException:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        if dataset is not None:
            # Finalizing now closes LeRobot's writers; left to the garbage collector, they
            # would write their metadata into the folder after it was removed.
            with contextlib.suppress(Exception):
                dataset.finalize()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if pool is not None:
            pool.shutdown(wait=True)
        if local_player is not None:
            local_player.close()
        if bars_were_enabled:
            datasets.enable_progress_bars()
    return out


def _episode_summary(record: dict[str, Any]) -> dict[str, Any]:
    """The ``episodes`` entry of ``meta/arfm_collection.json`` for one played episode."""
    job: EpisodeJob = record["job"]
    return {
        "episode_index": job.episode_index,
        "task": job.task,
        "task_index": job.task_index,
        "task_episode": job.task_episode,
        "state_seed": job.state_seed,
        "profile_index": job.profile_index,
        "profile": CORRUPTION_PROFILES[job.profile_index].name,
        "success": bool(record["success"]),
        "length": len(record["arrays"][ACTION_KEY]),
        "return": float(record["arrays"][REWARD_KEY].sum()),
    }


def collection_metadata(
    config: CollectConfig,
    tasks: tuple[str, ...],
    fps: int,
    episodes: list[dict[str, Any]],
    seconds: float,
) -> dict[str, Any]:
    """The content of ``meta/arfm_collection.json``."""
    frames = sum(e["length"] for e in episodes)
    return {
        "format_version": FORMAT_VERSION,
        "suite": config.suite,
        "repo_id": config.repo,
        "tasks": [
            {"task_index": i, "name": task, "instruction": INSTRUCTIONS[task]}
            for i, task in enumerate(tasks)
        ],
        "corruption_profiles": [
            {
                "index": i,
                "name": CORRUPTION_PROFILES[i].name,
                "quality_rank": CORRUPTION_PROFILES[i].quality_rank,
                "parameters": CORRUPTION_PROFILES[i].parameters(),
            }
            for i in range(len(CORRUPTION_PROFILES))
        ],
        "profile_assignment": "profiles[(task_episode + task_id + seed) % len(profiles)]",
        "profiles_cycled": [CORRUPTION_PROFILES[i].name for i in profile_indices(config.profiles)],
        "seeds": {
            "seed": config.seed,
            "state_seed": f"2 * (seed * {MAX_EPISODES} + task_episode), even; evaluation is odd",
            "corruption_rng": "numpy default_rng([11, seed, task_id, task_episode])",
            "task_ids": {task: TASK_IDS[task] for task in tasks},
        },
        "episodes_per_task": config.episodes_per_task,
        "image_size": config.image_size,
        "cameras": {key: CAMERAS[key] for key in IMAGE_KEYS} if config.images else {},
        "video": config.video,
        "fps": fps,
        "max_steps": {task: config.max_steps or MAX_STEPS[task] for task in tasks},
        "total_episodes": len(episodes),
        "total_frames": frames,
        "collection_seconds": round(seconds, 1),
        "workers": config.workers,
        "episodes": episodes,
    }
