"""The configs of reward labelling (frozen, validated on construction; docs/rewards.md, docs/algorithm.md).

Kept apart from the code that uses them so that building the ``arfm label`` command line imports
no image library.
"""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import dataclass, field
from typing import Literal

PRESETS = ("default", "paper")
# Of the sizes measured, the largest that keeps labelling 256-px cameras above 300 frames/s on
# 2 cores (benchmarks/label.py; docs/rewards.md, "Image size").
IMAGE_SIZE = 64


@dataclass(frozen=True)
class RewardConfig:
    """Constants of the reward components that the paper leaves open (docs/rewards.md, §2a)."""

    preset: Literal["default", "paper"] = "default"
    """default: the 13 components and the paper's weights, fixed to rank quality: (a) each smoothness term and each MSE divided by its dataset mean (unit-free; scales in arfm_labels.json), (b) bounded components as costs c - 1 (progress counted in gripper sub-goals against its group's reference S_ref, the low median over successful episodes; pauses do not count), (c) success as -1 per frame until the task is done plus, on a failed episode's last frame, the total cost of the costliest successful episode of its group (every failure ranks below every success), (e) a failed episode's last frame is no sub-goal: the frames of its last segment get no similarity credit (cost -1 on the six image terms and the joint term); paper: the table read literally. See docs/rewards.md."""
    failed_last_frame_goal: bool = False
    """default preset: keep a failed episode's last frame as the sub-goal of its last segment's similarity terms, i.e. without (e), as results/perturbation-state-go-without-e's perturbation comparison was labelled. The paper preset always does."""
    k_mse: float = 1.0
    """k_mse in exp(-k_mse * image MSE); images in [0, 1]; the default preset divides the MSE by its dataset mean first."""
    k_joint: float = 1.0
    """k_q in exp(-k_q * joint-position MSE); the default preset divides the MSE by its dataset mean first (unit-free)."""
    orb_features: int = 500
    """ORB: the most keypoints kept per image (OpenCV's default)."""
    orb_patch_size: int = 0
    """ORB patch and border size in pixels; 0 = min(31, image side / 4) (31 finds nothing in 64-px images)."""
    image_size: int | None = IMAGE_SIZE
    """Side in px that the image similarity components (MSE, SSIM, ORB) shrink camera frames to before comparing them: the longer side becomes this, the aspect ratio is kept (area interpolation); a camera no larger is compared as it is; 0 or none = always native. The default keeps labelling above 300 frames/s on 2 cores with 256-px cameras (docs/rewards.md)."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        for name in ("k_mse", "k_joint"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if self.orb_features < 1:
            raise ValueError(f"orb_features must be >= 1, got {self.orb_features}")
        if self.image_size is not None and self.image_size < 0:
            raise ValueError(f"image_size must be >= 0 (0 or none = native), got {self.image_size}")
        if self.orb_patch_size != 0 and self.orb_patch_size < 3:
            raise ValueError(f"orb_patch_size must be 0 (auto) or >= 3, got {self.orb_patch_size}")


@dataclass(frozen=True)
class SegmentationConfig:
    """Thresholds of the sub-goal key frames."""

    gripper_dim: int | Literal["auto"] = "auto"
    """Action dimension holding the gripper command (negative counts from the end); auto = every dimension whose name in meta/info.json contains "gripper" (both arms of bimanual data; one or two such names), else the last (Meta-World action[3], LIBERO action[6])."""
    gripper_threshold: float | Literal["auto"] = "auto"
    """A gripper command above this counts as closed; auto = 0 on Meta-World and LIBERO data (their commands are in [-1, 1]), else per gripper dimension the midpoint of the 1st and 99th percentiles of its command over the dataset's actions (50 for a gripper in [0, 100]; docs/rewards.md)."""
    gripper_min_hold: int = 3
    """A gripper change counts once the new state holds for this many frames (filters flicker)."""
    pause_speed_ratio: float = 0.05
    """A pause: joint speed below this fraction of the episode's reference speed."""
    pause_reference_quantile: float = 0.9
    """The reference speed: this quantile of the episode's joint speeds."""
    pause_min_s: float = 0.25
    """A pause marks a sub-goal when it lasts at least this many seconds."""

    def __post_init__(self) -> None:
        if self.gripper_min_hold < 1:
            raise ValueError(f"gripper_min_hold must be >= 1, got {self.gripper_min_hold}")
        if self.gripper_dim != "auto" and not isinstance(self.gripper_dim, int):
            raise ValueError(f"gripper_dim must be an integer or auto, got {self.gripper_dim!r}")
        if self.gripper_threshold != "auto" and not (
            isinstance(self.gripper_threshold, int | float)
            and math.isfinite(self.gripper_threshold)
        ):
            raise ValueError(
                f"gripper_threshold must be a finite number or auto, got {self.gripper_threshold!r}"
            )
        if not 0.0 <= self.pause_speed_ratio < 1.0:
            raise ValueError(f"pause_speed_ratio must be in [0, 1), got {self.pause_speed_ratio}")
        if not 0.0 < self.pause_reference_quantile <= 1.0:
            raise ValueError(
                f"pause_reference_quantile must be in (0, 1], got {self.pause_reference_quantile}"
            )
        if not (self.pause_min_s > 0 and math.isfinite(self.pause_min_s)):
            raise ValueError(f"pause_min_s must be a finite number > 0, got {self.pause_min_s}")


@dataclass(frozen=True)
class LabelConfig:
    """What ``arfm label`` computes and how (docs/rewards.md, docs/algorithm.md)."""

    camera_main: str | None = "auto"
    """Main (agent-view) camera key; auto = the layout's default (Meta-World corner, LIBERO image), else the first camera not named like a wrist camera, one with a word of its name starting front, top, main, ... first (docs/rewards.md); none = leave its components out."""
    camera_wrist: str | None = "auto"
    """Wrist/gripper camera key; auto = the layout's default (Meta-World gripperPOV, LIBERO image2), else the first camera whose name contains wrist, gripper or hand; none = leave its components out."""
    joints: str | None = "auto"
    """Joint-position key; auto = observation.joints (Meta-World), observation.state (LIBERO), else observation.joints if present, else observation.state; none = leave its components out."""
    success: str | None = "auto"
    """Episode success: auto (arfm_collection.json, else next.success), a bool column (any frame true), all (every episode: demonstration-only data such as LIBERO), none (no success term, and so no time-to-success cost)."""
    success_file: str | None = None
    """JSON file of the episodes' outcomes, taking the place of --success: {"failed": [3, 7]} (every other episode successful), {"successful": [0, 1]} (every other episode failed), or both lists naming every episode once (docs/rewards.md)."""
    allow_missing: bool = False
    """Label even when the reward would see no observation (no camera and no joint component, only the action terms, progress and success); otherwise arfm label stops and names the options that would add one."""
    gamma: float = 1.0
    """Discount of the return-to-go (1 = undiscounted, as in ReinboT and the paper)."""
    rtg_normalization: Literal["none", "per_step"] = "none"
    """none, or per_step: G_t divided by the number of remaining steps T - t."""
    group: Literal["task", "suite", "all"] = "task"
    """Samples whose returns the leave-one-out advantage compares."""
    standardize: bool = True
    """Divide the advantages by their group's standard deviation (false: the paper's centring only)."""
    workers: int = 2
    """Worker processes labelling episodes in parallel (1 = in this process)."""
    plots: bool = True
    """Write the PNG plots into arfm_plots/."""
    plot_episodes: int = 3
    """Episodes whose components are plotted along time."""
    progress: bool = True
    """Show a progress bar."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Constants of the reward components."""
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    """Thresholds of the sub-goal key frames."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if self.rtg_normalization not in ("none", "per_step"):
            raise ValueError(
                f"rtg_normalization must be none or per_step, got {self.rtg_normalization!r}"
            )
        if self.group not in ("task", "suite", "all"):
            raise ValueError(f"group must be task, suite or all, got {self.group!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.plot_episodes < 1:
            raise ValueError(f"plot_episodes must be >= 1, got {self.plot_episodes}")
        for name in ("camera_main", "camera_wrist", "joints", "success"):
            if getattr(self, name) == "":
                raise ValueError(f"{name}: give a key, auto or none")
        if self.success_file == "":
            raise ValueError("success_file: give a path or none")
        if self.success_file is not None and self.success != "auto":
            raise ValueError(
                f"give --success or --success_file, not both (got --success {self.success} and "
                f"--success_file {self.success_file})"
            )


NOT_LABELS = ("workers", "plots", "plot_episodes", "progress", "allow_missing")
"""LabelConfig fields that do not change the labels: how the labeller runs, what it draws, and
whether it may run with few components (it labels the same either way)."""


def label_settings(config: dict) -> dict:
    """The settings of a LabelConfig dict that decide the labels (the labels' own record of
    their config, or the one wanted): two label tables with equal settings on one dataset are
    equal. A record written before a field existed gets that field's default (a new option
    whose default leaves the labels unchanged does not make existing labels look stale)."""
    from arfm.config import from_dict, to_dict

    # A record of fields that no longer exist is compared as it is (so it differs).
    with contextlib.suppress(ValueError, TypeError):
        config = to_dict(from_dict(LabelConfig, config))
    return json.loads(json.dumps({k: v for k, v in config.items() if k not in NOT_LABELS}))
