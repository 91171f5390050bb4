"""The reward components of one episode, from its arrays (no dataset, no I/O)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from arfm.rewards import components as C
from arfm.rewards.config import RewardConfig, SegmentationConfig
from arfm.rewards.segmentation import GripperRule, Segmentation, segment_episode


@dataclass(frozen=True, eq=False)
class EpisodeInputs:
    """What the components of one episode of T frames are computed from; None = not available."""

    actions: np.ndarray
    """[T, D_a]; the gripper command is one of its dims."""
    joints: np.ndarray | None = None
    """[T, D_q] joint positions."""
    camera_main: np.ndarray | None = None
    """uint8 [T, H, W, 3]."""
    camera_wrist: np.ndarray | None = None
    """uint8 [T, H', W', 3]."""
    success: bool | None = None
    """Whether the episode succeeded."""
    success_frame: int | None = None
    """First frame from which the task is done (next.success); None: the last frame if successful."""

    def has(self, needs: str) -> bool:
        return getattr(self, "actions" if needs == "action" else needs) is not None


DEFAULT_REWARD = RewardConfig()
DEFAULT_SEGMENTATION = SegmentationConfig()

_Compute = Callable[[EpisodeInputs, Segmentation, float, RewardConfig], np.ndarray]

# How each component of the table is computed: (inputs, segments, fps, config) -> [T].
COMPUTE: dict[str, _Compute] = {
    "img_mse_main": lambda x, s, fps, r: C.image_mse_reward(x.camera_main, s.goal, r.k_mse),
    "img_ssim_main": lambda x, s, fps, r: C.image_ssim_reward(x.camera_main, s.goal),
    "img_orb_main": lambda x, s, fps, r: C.image_orb_reward(
        x.camera_main, s.goal, r.orb_features, r.orb_patch_size
    ),
    "img_mse_wrist": lambda x, s, fps, r: C.image_mse_reward(x.camera_wrist, s.goal, r.k_mse),
    "img_ssim_wrist": lambda x, s, fps, r: C.image_ssim_reward(x.camera_wrist, s.goal),
    "img_orb_wrist": lambda x, s, fps, r: C.image_orb_reward(
        x.camera_wrist, s.goal, r.orb_features, r.orb_patch_size
    ),
    "joint_mse": lambda x, s, fps, r: C.joint_mse_reward(x.joints, s.goal, r.k_joint),
    "progress": lambda x, s, fps, r: C.progress_reward(s.segment, s.n_segments),
    "joint_vel": lambda x, s, fps, r: C.joint_velocity_reward(x.joints, fps),
    "joint_acc": lambda x, s, fps, r: C.joint_acceleration_reward(x.joints, fps),
    "action_vel": lambda x, s, fps, r: C.action_velocity_reward(x.actions),
    "action_acc": lambda x, s, fps, r: C.action_acceleration_reward(x.actions),
    "success": lambda x, s, fps, r: C.success_reward(bool(x.success), len(x.actions)),
}


def _as_cost(name: str) -> _Compute:
    paper = COMPUTE[name]
    return lambda x, s, fps, r: paper(x, s, fps, r) - 1.0


def done_frame(x: EpisodeInputs) -> int | None:
    """The first frame from which the task is done; None for an episode that is not successful."""
    if not x.success:
        return None
    return x.success_frame if x.success_frame is not None else len(x.actions) - 1


def subgoals_counted(seg: Segmentation, length: int) -> np.ndarray:
    """The default preset's n(t) [T]: 1 + the number of gripper-change key frames before t.

    The sub-goal segment index of frame t when only gripper changes cut the episode: pauses are
    not task progress, and the last frame is a sub-goal only where the task is done there (the
    labeller sets progress to 1 from the done frame). :func:`arfm.rewards.presets.progress_cost`
    turns it into the cost ``min(n(t), S_ref) / S_ref - 1``.
    """
    before = np.searchsorted(seg.gripper_frames, np.arange(length), side="left")
    return 1.0 + before.astype(np.float64)


# The default preset's per-episode values (docs/rewards.md, arfm.rewards.presets): bounded components as
# costs c - 1; the MSEs raw and the smoothness terms as the paper's, because the labeller divides
# both by their dataset means; progress as the count n(t) of gripper sub-goals, which the labeller
# measures against its group's reference S_ref; success as the cost "not yet done".
COMPUTE_DEFAULT: dict[str, _Compute] = {
    **{name: _as_cost(name) for name in COMPUTE if "ssim" in name or "orb" in name},
    "img_mse_main": lambda x, s, fps, r: C.image_mse(x.camera_main, s.goal),
    "img_mse_wrist": lambda x, s, fps, r: C.image_mse(x.camera_wrist, s.goal),
    "joint_mse": lambda x, s, fps, r: C.joint_mse(x.joints, s.goal),
    "progress": lambda x, s, fps, r: subgoals_counted(s, len(x.actions)),
    **{name: COMPUTE[name] for name in ("joint_vel", "joint_acc", "action_vel", "action_acc")},
    "success": lambda x, s, fps, r: C.not_done_cost(done_frame(x), len(x.actions)),
}
COMPUTE_OF = {"paper": COMPUTE, "default": COMPUTE_DEFAULT}


def label_episode(
    inputs: EpisodeInputs,
    fps: float,
    reward: RewardConfig = DEFAULT_REWARD,
    segmentation: SegmentationConfig = DEFAULT_SEGMENTATION,
    gripper: GripperRule | None = None,
) -> tuple[dict[str, np.ndarray], Segmentation]:
    """Every component whose input is available, name -> [T] float64 in table order, and the
    sub-goal segments.

    Camera frames are compared at ``reward.image_size`` (:func:`arfm.rewards.components.shrink`).
    ``gripper``: the dataset's gripper rule (None: the config's, measured on this episode alone).
    Under the default preset these are the per-episode values that
    :func:`arfm.rewards.presets.apply_scales`, :func:`arfm.rewards.presets.progress_cost` and the
    failure cost complete with dataset-wide statistics; under the paper preset they are the components.
    """
    if reward.image_size:
        inputs = replace(
            inputs,
            camera_main=C.shrink(inputs.camera_main, reward.image_size),
            camera_wrist=C.shrink(inputs.camera_wrist, reward.image_size),
        )
    seg = segment_episode(inputs.actions, inputs.joints, fps, segmentation, gripper)
    compute = COMPUTE_OF[reward.preset]
    out = {
        c.name: compute[c.name](inputs, seg, fps, reward)
        for c in C.COMPONENTS
        if inputs.has(c.needs)
    }
    return out, seg
