"""Environment slots for the evaluation runner, stepped in this process or in worker processes.

A *slot* plays one episode at a time: ``reset`` gives it a task, an initial state and a noise
stream; ``step`` executes one (perturbed) action. Slots keep their environment while the task
stays the same (the runner schedules episodes task-major), so few environments are built.
:class:`EnvPool` owns N slots; with ``workers > 1`` slot i lives in worker i % workers, and a
``step`` of the batch runs in all workers at once. Workers are spawned (EGL contexts and
``fork`` do not mix). Results do not depend on the number of workers: every random choice of
an episode comes from that episode's own seeds.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np

from arfm.envs.env import MetaWorldEnv
from arfm.envs.noise import ActionNoiseEnv
from arfm.envs.seeds import noise_rng

VIDEO_CAMERA = "corner"


@dataclass(frozen=True)
class EpisodeSpec:
    """What a slot needs to start one evaluation episode."""

    task: str
    task_index: int
    episode: int
    state_seed: int
    seed: int
    sigma: float
    max_steps: int
    record_video: bool


@dataclass(frozen=True)
class SlotStep:
    """What a slot reports after one step."""

    success: bool
    done: bool
    length: int
    obs: dict[str, np.ndarray] | None
    video: np.ndarray | None
    """Frames [T + 1, V, V, 3] uint8 of the recorded episode, sent once it is done."""
    fps: int
    """The environment's control rate (frames per second of a video)."""


class Slot:
    """One environment slot (see the module docstring)."""

    def __init__(self, image_size: int, video_size: int) -> None:
        self.image_size = image_size
        self.video_size = video_size
        self._env: MetaWorldEnv | None = None
        self._noisy: ActionNoiseEnv | None = None
        self._frames: list[np.ndarray] | None = None

    def reset(self, spec: EpisodeSpec, image_keys: tuple[str, ...]) -> dict[str, np.ndarray]:
        if self._env is None or self._env.task != spec.task:
            self.close()
            self._env = MetaWorldEnv(spec.task, image_size=self.image_size)
        self._env.max_steps = spec.max_steps
        self._noisy = ActionNoiseEnv(self._env, spec.sigma)
        self._noisy.reset(spec.state_seed, noise_rng(spec.seed, spec.task, spec.episode))
        self._frames = [self._video_frame()] if spec.record_video else None
        return self._env.observation(image_keys)

    def step(self, action: np.ndarray, image_keys: tuple[str, ...], observe: bool) -> SlotStep:
        assert self._noisy is not None and self._env is not None, "reset() first"
        step = self._noisy.step(action)
        done = step.success or step.truncated
        if self._frames is not None:
            self._frames.append(self._video_frame())
        video = None
        if done and self._frames is not None:
            video, self._frames = np.stack(self._frames), None
        return SlotStep(
            success=step.success,
            done=done,
            length=self._env.steps,
            obs=self._env.observation(image_keys) if observe and not done else None,
            video=video,
            fps=self._env.fps,
        )

    def _video_frame(self) -> np.ndarray:
        assert self._env is not None
        return self._env.render(VIDEO_CAMERA, self.video_size)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


class _SlotGroup:
    """The slots one process owns, addressed by their global slot index."""

    def __init__(self, image_size: int, video_size: int) -> None:
        self.image_size = image_size
        self.video_size = video_size
        self.slots: dict[int, Slot] = {}

    def _slot(self, index: int) -> Slot:
        if index not in self.slots:
            self.slots[index] = Slot(self.image_size, self.video_size)
        return self.slots[index]

    def reset(self, specs: dict[int, EpisodeSpec], image_keys: tuple[str, ...]):
        return {i: self._slot(i).reset(spec, image_keys) for i, spec in specs.items()}

    def step(self, actions: dict[int, np.ndarray], image_keys: tuple[str, ...], observe: bool):
        return {i: self.slots[i].step(a, image_keys, observe) for i, a in actions.items()}

    def close(self) -> None:
        for slot in self.slots.values():
            slot.close()
        self.slots.clear()


def _worker_main(conn, image_size: int, video_size: int) -> None:
    import arfm.envs  # noqa: F401  (sets MUJOCO_GL before MuJoCo loads in this process)
    from arfm.threads import worker_threads

    worker_threads()

    group = _SlotGroup(image_size, video_size)
    try:
        while True:
            command, args = conn.recv()
            if command == "close":
                break
            try:
                conn.send(("ok", getattr(group, command)(*args)))
            except Exception:
                conn.send(("error", traceback.format_exc()))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        group.close()
        conn.close()


class EnvPool:
    """N environment slots, stepped together; see the module docstring."""

    def __init__(self, image_size: int, video_size: int, workers: int = 1) -> None:
        self.workers = workers
        self._local: _SlotGroup | None = None
        self._conns: list[Any] = []
        self._procs: list[Any] = []
        if workers == 1:
            self._local = _SlotGroup(image_size, video_size)
            return
        from arfm.threads import claim

        claim(workers)  # a training started beside it leaves these cores alone
        ctx = multiprocessing.get_context("spawn")
        for _ in range(workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(
                target=_worker_main, args=(child, image_size, video_size), daemon=True
            )
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    def _call(self, command: str, per_slot: dict[int, Any], *extra: Any) -> dict[int, Any]:
        if self._local is not None:
            return getattr(self._local, command)(per_slot, *extra)
        shares: list[dict[int, Any]] = [{} for _ in self._conns]
        for i, value in per_slot.items():
            shares[i % self.workers][i] = value
        busy = [w for w, share in enumerate(shares) if share]
        for w in busy:
            self._conns[w].send((command, (shares[w], *extra)))
        out: dict[int, Any] = {}
        for w in busy:
            try:
                status, value = self._conns[w].recv()
            except EOFError as err:
                raise RuntimeError(
                    f"evaluation worker {w} died (exit code {self._procs[w].exitcode})"
                ) from err
            if status == "error":
                raise RuntimeError(f"evaluation worker {w} failed:\n{value}")
            out.update(value)
        return out

    def reset(
        self, specs: dict[int, EpisodeSpec], image_keys: tuple[str, ...]
    ) -> dict[int, dict[str, np.ndarray]]:
        """Start an episode in each given slot; their first observations."""
        return self._call("reset", specs, image_keys)

    def step(
        self, actions: dict[int, np.ndarray], image_keys: tuple[str, ...], observe: bool
    ) -> dict[int, SlotStep]:
        """One step in each given slot; observations only when ``observe`` (and not done)."""
        return self._call("step", actions, image_keys, observe)

    def close(self) -> None:
        if self._local is not None:
            self._local.close()
        for conn in self._conns:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(("close", ()))
            conn.close()
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []
