"""Sub-goal segmentation of an episode (ReinboT's key frames; docs/rewards.md).

An episode of T frames is cut at key frames:

- gripper changes: the first frame t whose binarised gripper command (closed = command >
  ``gripper_threshold``) differs from the current state and keeps the new state for
  ``gripper_min_hold`` frames (t included); noise-induced flicker shorter than that is ignored.
  With two grippers (bimanual data) either one's changes cut the episode;
- pauses: the first frame of a run of frames whose joint speed |q'_t| stays below
  ``pause_speed_ratio`` times a reference speed (the ``pause_reference_quantile`` of the episode's
  speeds, so the threshold is free of the joints' units and the dataset's fps) for at least
  ``pause_min_s`` seconds. The frame where the arm comes to rest is the sub-goal it reached. A run
  starting at frame 1 is the arm at rest before it sets off, not a sub-goal, and is skipped;
- the last frame, always.

Segment j (1-based) holds the frames (k_{j-1}, k_j] for sorted key frames k_1 < ... < k_S
(k_0 = -1); the sub-goal of every frame of segment j is frame k_j.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from arfm.rewards.components import joint_speed
from arfm.rewards.config import SegmentationConfig


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Sub-goal segments of one episode of T frames."""

    key_frames: np.ndarray
    """[S] int64, ascending; the last is T - 1."""
    segment: np.ndarray
    """[T] int64: the 1-based segment n(t) of each frame."""
    goal: np.ndarray
    """[T] int64: the frame holding each frame's sub-goal (the last frame of its segment)."""
    gripper_frames: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """[K] int64, ascending: the key frames that are gripper changes (the default preset's
    progress counts these only; pauses and the last frame are not task progress)."""

    @property
    def n_segments(self) -> int:
        return len(self.key_frames)


@dataclass(frozen=True)
class GripperRule:
    """Where the gripper commands are and when each counts as closed (resolved, no auto)."""

    dims: tuple[int, ...]
    """Action dimensions of the gripper commands (one per gripper)."""
    thresholds: tuple[float, ...]
    """Per dimension: a command above it counts as closed."""


def gripper_range(command: np.ndarray) -> tuple[float, float]:
    """The 1st and 99th percentiles of a gripper command [N] (finite values only; (0, 0) when
    there is none): its range, robust to a few outliers."""
    command = np.asarray(command, dtype=np.float64)
    finite = command[np.isfinite(command)]
    if not len(finite):
        return 0.0, 0.0
    low, high = np.percentile(finite, [1.0, 99.0])
    return float(low), float(high)


def gripper_midpoint(command: np.ndarray) -> float:
    """The ``auto`` threshold of a gripper command [N]: the midpoint of :func:`gripper_range`."""
    low, high = gripper_range(command)
    return (low + high) / 2.0


def gripper_rule(
    cfg: SegmentationConfig, actions: np.ndarray, dims: tuple[int, ...] | None = None
) -> GripperRule:
    """The rule of ``cfg`` on ``actions`` [N, D_a]: ``dims`` where given (what the labeller found
    in the dataset's action names), else ``cfg.gripper_dim`` (auto: the last); an ``auto``
    threshold is measured on these actions (the labeller passes the whole dataset's)."""
    actions = np.asarray(actions)
    if dims is None:
        dims = (-1,) if cfg.gripper_dim == "auto" else (int(cfg.gripper_dim),)
    dims = tuple(d % actions.shape[1] for d in dims)
    if cfg.gripper_threshold == "auto":
        thresholds = tuple(gripper_midpoint(actions[:, d]) for d in dims)
    else:
        thresholds = (float(cfg.gripper_threshold),) * len(dims)
    return GripperRule(dims=dims, thresholds=thresholds)


def gripper_change_frames(gripper: np.ndarray, threshold: float, min_hold: int) -> np.ndarray:
    """Frames where the debounced gripper state changes; command [T] -> int64 [K]."""
    closed = np.asarray(gripper) > threshold
    changes = []
    state = closed[0] if len(closed) else False
    for t in range(1, len(closed) - min_hold + 1):
        if closed[t] != state and bool(np.all(closed[t : t + min_hold] == closed[t])):
            changes.append(t)
            state = closed[t]
    return np.asarray(changes, dtype=np.int64)


def pause_start_frames(
    speed: np.ndarray, fps: float, ratio: float, quantile: float, min_s: float
) -> np.ndarray:
    """First frames of the pauses (see the module docstring); joint speed [T] -> int64 [K]."""
    speed = np.asarray(speed, dtype=np.float64)
    if len(speed) < 2:
        return np.zeros(0, dtype=np.int64)
    reference = float(np.quantile(speed[1:], quantile))
    if reference <= 0.0:
        return np.zeros(0, dtype=np.int64)  # an arm that never moves has no pause to mark
    still = speed < ratio * reference
    still[0] = False  # frame 0 has no velocity of its own
    min_frames = max(1, math.ceil(min_s * fps - 1e-9))
    starts = []
    t = 1
    while t < len(still):
        if still[t]:
            end = t
            while end + 1 < len(still) and still[end + 1]:
                end += 1
            if t > 1 and end - t + 1 >= min_frames:
                starts.append(t)
            t = end + 1
        else:
            t += 1
    return np.asarray(starts, dtype=np.int64)


def segments_from_key_frames(key_frames: np.ndarray, length: int) -> Segmentation:
    """Segments of an episode of ``length`` frames cut at ``key_frames`` (plus its last frame)."""
    if length < 1:
        raise ValueError("an episode needs at least one frame")
    keys = np.unique(np.append(np.asarray(key_frames, dtype=np.int64), length - 1))
    if keys[0] < 0 or keys[-1] > length - 1:
        raise ValueError(f"key frames must lie in [0, {length - 1}], got {keys.tolist()}")
    segment = np.searchsorted(keys, np.arange(length), side="left").astype(np.int64) + 1
    return Segmentation(key_frames=keys, segment=segment, goal=keys[segment - 1])


def segment_episode(
    actions: np.ndarray,
    joints: np.ndarray | None,
    fps: float,
    cfg: SegmentationConfig,
    gripper: GripperRule | None = None,
) -> Segmentation:
    """Sub-goal segments from the gripper commands (actions [T, D_a]) and pauses (joints [T, D_q]).

    ``gripper``: the dataset's rule; None = :func:`gripper_rule` of ``cfg`` on this episode alone.
    Without joints, only gripper changes and the last frame cut the episode.
    """
    actions = np.asarray(actions)
    rule = gripper if gripper is not None else gripper_rule(cfg, actions)
    changes = [
        gripper_change_frames(actions[:, d], threshold, cfg.gripper_min_hold)
        for d, threshold in zip(rule.dims, rule.thresholds, strict=True)
    ]
    gripper_frames = np.unique(np.concatenate(changes)).astype(np.int64)
    keys = [gripper_frames]
    if joints is not None:
        speed = joint_speed(joints, fps)
        keys.append(
            pause_start_frames(
                speed, fps, cfg.pause_speed_ratio, cfg.pause_reference_quantile, cfg.pause_min_s
            )
        )
    seg = segments_from_key_frames(np.concatenate(keys), len(actions))
    return replace(seg, gripper_frames=gripper_frames)
