"""The evaluation runner's configuration (no simulator imports: the CLI builds it cheaply)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from arfm.envs.noise import check_sigma
from arfm.envs.observation import check_image_size
from arfm.envs.seeds import MAX_EPISODES
from arfm.envs.suites import resolve_tasks


@dataclass(frozen=True)
class RunnerConfig:
    """Which episodes the runner plays, and how."""

    suite: str = "tiny"
    """Suite to evaluate (a key of arfm.envs.SUITES)."""
    tasks: tuple[str, ...] | None = None
    """Subset of the suite's tasks; None evaluates all of them."""
    episodes_per_task: int = 50
    """Episodes per task, from fixed evaluation initial states 0..episodes_per_task-1."""
    noise_std: float = 0.0
    """sigma of the Gaussian noise added to every executed action (docs/benchmark.md)."""
    n_action_steps: int | None = None
    """Actions executed per chunk before the next policy call; None: the policy's n_action_steps, else the whole chunk."""
    max_steps: int | None = None
    """Step limit of every episode; None uses each task's limit (arfm.envs.suites.MAX_STEPS)."""
    n_envs: int | None = None
    """Environments stepped together (the policy's batch size); best a multiple of the task count. None: the multiple nearest 10."""
    workers: int = 1
    """Processes stepping the environments; 1 steps them in this process."""
    image_size: int = 64
    """Side S of the camera images [S, S, 3] given to the policy."""
    seed: int = 0
    """Base seed of the evaluation initial states and action noise."""
    video_episodes: int = 0
    """Per task, record the first this many episodes as mp4 (corner camera)."""
    video_dir: str | None = None
    """Directory of the mp4 files; needed when video_episodes > 0."""
    video_size: int = 256
    """Side of the video frames in pixels."""

    def __post_init__(self) -> None:
        resolve_tasks(self.suite, self.tasks)
        _check_int("episodes_per_task", self.episodes_per_task, 1, MAX_EPISODES)
        check_sigma(self.noise_std)
        if self.n_action_steps is not None:
            _check_int("n_action_steps", self.n_action_steps, 1, 100_000)
        if self.max_steps is not None:
            _check_int("max_steps", self.max_steps, 1, 100_000)
        if self.n_envs is not None:
            _check_int("n_envs", self.n_envs, 1, 4096)
        _check_int("workers", self.workers, 1, 256)
        check_image_size(self.image_size)
        check_image_size(self.video_size, "video_size")
        if self.video_size % 2:
            raise ValueError(f"video_size must be even (H.264 4:2:0), got {self.video_size}")
        _check_int("seed", self.seed, 0, 2**31 - 1)
        _check_int("video_episodes", self.video_episodes, 0, MAX_EPISODES)
        if self.video_episodes > 0 and not self.video_dir:
            raise ValueError("video_episodes > 0 needs a video_dir to write the mp4 files to")


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
