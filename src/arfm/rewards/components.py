"""The 13 dense reward components of the paper (Table "Dense reward components and weights").

``COMPONENTS`` is the one table of names, weights and inputs (docs/rewards.md); everything else in arfm
reads it. Each component is a function of one episode returning a reward per frame [T]:

    img_mse_*    exp(-k_mse MSE(o_t, o*_t)), images scaled to [0, 1]
    img_ssim_*   exp(SSIM(o_t, o*_t) - 1)                               (scikit-image)
    img_orb_*    exp(sim - 1), sim = cross-checked Hamming ORB matches / min(#keypoints), 0 when
                 either image has no keypoint                           (OpenCV)
    joint_mse    exp(-k_joint MSE(q_t, q*_t))
    progress     n(t) / S: t's sub-goal segment (1-based) over the number of segments
    joint_vel    -|q'_t|^2,  q'_t  = (q_t - q_{t-1}) fps                  (0 at t = 0)
    joint_acc    -|q''_t|^2, q''_t = (q_t - 2 q_{t-1} + q_{t-2}) fps^2    (0 at t < 2)
    action_vel   -|a_{t-1} - a_t|^2                                      (0 at t = 0)
    action_acc   -|a_{t-2} - 2 a_{t-1} + a_t|^2                          (0 at t < 2)
    success      1{episode successful}, on every frame

That is the ``paper`` preset. The ``default`` preset (:mod:`arfm.rewards.presets`, docs/rewards.md)
keeps the components and weights and changes their form: bounded components c enter as c - 1,
the MSEs and smoothness terms are divided by their dataset means, and ``success`` is the cost
"task not yet done at frame t" (:func:`not_done_cost`) plus a failure cost.

o*_t, q*_t are the image and joint positions at the last frame of t's sub-goal segment
(:mod:`arfm.rewards.segmentation`). Shapes: T frames, images uint8 [T, H, W, C], joints [T, D_q],
actions [T, D_a], ``goal`` [T] (frame index of each frame's sub-goal).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from skimage.metrics import structural_similarity


@dataclass(frozen=True)
class Component:
    """One row of the paper's reward table."""

    name: str
    """Column of the label table."""
    description: str
    weight: float
    """Weight in the dense reward (paper table)."""
    needs: str
    """The dataset input it is computed from: camera_main | camera_wrist | joints | action | success."""


COMPONENTS: tuple[Component, ...] = (
    Component("img_mse_main", "main-camera image MSE to the sub-goal", 0.1 / 13, "camera_main"),
    Component("img_ssim_main", "main-camera image SSIM to the sub-goal", 0.1 / 13, "camera_main"),
    Component(
        "img_orb_main", "main-camera ORB similarity to the sub-goal", 0.1 / 13, "camera_main"
    ),
    Component("img_mse_wrist", "wrist-camera image MSE to the sub-goal", 0.1 / 13, "camera_wrist"),
    Component(
        "img_ssim_wrist", "wrist-camera image SSIM to the sub-goal", 0.1 / 13, "camera_wrist"
    ),
    Component(
        "img_orb_wrist", "wrist-camera ORB similarity to the sub-goal", 0.1 / 13, "camera_wrist"
    ),
    Component("joint_mse", "joint-position MSE to the sub-goal state", 0.1 / 13, "joints"),
    # Sub-goal segments always exist: the gripper command (an action dim) and the last frame.
    Component(
        "progress", "task progress: sub-goal segment / number of segments", 0.1 / 13, "action"
    ),
    Component("joint_vel", "joint velocity -|q'|^2", 0.1 / 13, "joints"),
    Component("joint_acc", "joint acceleration -|q''|^2", 0.1 / 13, "joints"),
    Component("action_vel", "action velocity -|a_{t-1} - a_t|^2", 0.01 / 13, "action"),
    Component(
        "action_acc", "action acceleration -|a_{t-2} - 2a_{t-1} + a_t|^2", 0.01 / 13, "action"
    ),
    Component("success", "task success 1{episode successful}", 0.1 / 13, "success"),
)
WEIGHTS: dict[str, float] = {c.name: c.weight for c in COMPONENTS}
COMPONENT_NAMES: tuple[str, ...] = tuple(c.name for c in COMPONENTS)


def weighted_sum(components: Mapping[str, np.ndarray]) -> np.ndarray:
    """The dense reward [T]: sum of weight * component over the components present, in table order.

    Components absent from ``components`` contribute nothing; their weight is not given to the
    others (docs/rewards.md).
    """
    unknown = set(components) - set(WEIGHTS)
    if unknown:
        raise KeyError(f"unknown reward components {sorted(unknown)}")
    if not components:
        raise ValueError("no reward component to sum")
    total = None
    for c in COMPONENTS:
        if c.name in components:
            term = c.weight * np.asarray(components[c.name], dtype=np.float64)
            total = term if total is None else total + term
    return total


# ---- images -------------------------------------------------------------------------------


def shrunk_size(height: int, width: int, side: int | None) -> tuple[int, int]:
    """(height, width) of a frame compared at ``side`` (:func:`shrink`)."""
    if not side or max(height, width) <= side:
        return height, width
    scale = side / max(height, width)
    return max(1, round(height * scale)), max(1, round(width * scale))


def shrink(frames: np.ndarray | None, side: int | None) -> np.ndarray | None:
    """Frames [T, H, W, C] with their longer side scaled down to ``side`` px, aspect ratio kept
    (OpenCV's area interpolation, which averages the pixels each output pixel covers); frames
    no larger than that, ``side`` 0 or None, and None come back unchanged (the same array)."""
    if frames is None:
        return None
    h, w = shrunk_size(*frames.shape[1:3], side)
    if (h, w) == frames.shape[1:3]:
        return frames
    out = [cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in frames]  # (width, height)
    return np.stack(out).reshape(len(frames), h, w, *frames.shape[3:])


def image_mse_reward(frames: np.ndarray, goal: np.ndarray, k_mse: float) -> np.ndarray:
    """exp(-k_mse * mean((o_t - o*_t)^2)) with pixels in [0, 1]; uint8 [T, H, W, C] -> [T]."""
    out = np.empty(len(frames), dtype=np.float64)
    scale = 255.0**2 * frames[0].size
    for t, g in enumerate(goal):
        # Squared uint8 differences summed in int64 are exact; one division gives the mean.
        d = frames[t].astype(np.int64) - frames[g].astype(np.int64)
        out[t] = np.exp(-k_mse * float(np.sum(d * d)) / scale)
    return out


def image_mse(frames: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """mean((o_t - o*_t)^2) with pixels in [0, 1]; uint8 [T, H, W, C] -> [T]."""
    out = np.empty(len(frames), dtype=np.float64)
    scale = 255.0**2 * frames[0].size
    for t, g in enumerate(goal):
        d = frames[t].astype(np.int64) - frames[g].astype(np.int64)
        out[t] = float(np.sum(d * d)) / scale
    return out


def image_ssim_reward(frames: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """exp(SSIM(o_t, o*_t) - 1), scikit-image's SSIM averaged over channels; [T, H, W, C] -> [T]."""
    out = np.empty(len(frames), dtype=np.float64)
    for t, g in enumerate(goal):
        s = structural_similarity(frames[t], frames[g], channel_axis=-1, data_range=255)
        out[t] = np.exp(s - 1.0)
    return out


def orb_patch_size(height: int, width: int, configured: int = 0) -> int:
    """The ORB patch size used for images of this size (see ``RewardConfig.orb_patch_size``)."""
    return configured if configured else max(3, min(31, min(height, width) // 4))


def orb_similarity(
    frames: np.ndarray, goal: np.ndarray, n_features: int = 500, patch_size: int = 0
) -> np.ndarray:
    """sim_t = cross-checked Hamming matches(o_t, o*_t) / min(#keypoints); [T, H, W, C] -> [T].

    0 where either image has no keypoint. Descriptors are computed once per frame.
    """
    h, w = frames.shape[1:3]
    patch = orb_patch_size(h, w, patch_size)
    orb = cv2.ORB_create(nfeatures=n_features, edgeThreshold=patch, patchSize=patch)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    descriptors = []
    for img in frames:
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
        descriptors.append(orb.detectAndCompute(np.ascontiguousarray(gray), None)[1])
    sim = np.zeros(len(frames), dtype=np.float64)
    for t, g in enumerate(goal):
        a, b = descriptors[t], descriptors[int(g)]
        if a is None or b is None or len(a) == 0 or len(b) == 0:
            continue
        sim[t] = len(matcher.match(a, b)) / min(len(a), len(b))
    return sim


def image_orb_reward(
    frames: np.ndarray, goal: np.ndarray, n_features: int = 500, patch_size: int = 0
) -> np.ndarray:
    """exp(sim_t - 1) with sim_t of :func:`orb_similarity`; [T, H, W, C] -> [T]."""
    return np.exp(orb_similarity(frames, goal, n_features, patch_size) - 1.0)


# ---- joints and actions -----------------------------------------------------------------


def first_difference(x: np.ndarray) -> np.ndarray:
    """x_t - x_{t-1}, 0 at t = 0; [T, D] -> [T, D] (float64)."""
    x = np.asarray(x, dtype=np.float64)
    d = np.zeros_like(x)
    d[1:] = x[1:] - x[:-1]
    return d


def second_difference(x: np.ndarray) -> np.ndarray:
    """x_t - 2 x_{t-1} + x_{t-2}, 0 at t < 2; [T, D] -> [T, D] (float64)."""
    x = np.asarray(x, dtype=np.float64)
    d = np.zeros_like(x)
    d[2:] = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return d


def joint_speed(joints: np.ndarray, fps: float) -> np.ndarray:
    """|q'_t| in joint units per second, 0 at t = 0; [T, D_q] -> [T]."""
    return np.linalg.norm(first_difference(joints) * fps, axis=1)


def joint_mse(joints: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """mean_d (q_t - q*_t)^2; [T, D_q] -> [T]."""
    q = np.asarray(joints, dtype=np.float64)
    return np.mean((q - q[goal]) ** 2, axis=1)


def joint_mse_reward(joints: np.ndarray, goal: np.ndarray, k_joint: float) -> np.ndarray:
    """exp(-k_joint * mean_d (q_t - q*_t)^2); [T, D_q] -> [T]."""
    q = np.asarray(joints, dtype=np.float64)
    return np.exp(-k_joint * np.mean((q - q[goal]) ** 2, axis=1))


def joint_velocity_reward(joints: np.ndarray, fps: float) -> np.ndarray:
    """-|q'_t|^2 with q'_t = (q_t - q_{t-1}) fps; [T, D_q] -> [T]."""
    return -np.sum((first_difference(joints) * fps) ** 2, axis=1)


def joint_acceleration_reward(joints: np.ndarray, fps: float) -> np.ndarray:
    """-|q''_t|^2 with q''_t = (q_t - 2 q_{t-1} + q_{t-2}) fps^2; [T, D_q] -> [T]."""
    return -np.sum((second_difference(joints) * fps**2) ** 2, axis=1)


def action_velocity_reward(actions: np.ndarray) -> np.ndarray:
    """-|a_{t-1} - a_t|^2; [T, D_a] -> [T]."""
    return -np.sum(first_difference(actions) ** 2, axis=1)


def action_acceleration_reward(actions: np.ndarray) -> np.ndarray:
    """-|a_{t-2} - 2 a_{t-1} + a_t|^2; [T, D_a] -> [T]."""
    return -np.sum(second_difference(actions) ** 2, axis=1)


def progress_reward(segment: np.ndarray, n_segments: int) -> np.ndarray:
    """n(t) / S with n(t) the 1-based segment of frame t; [T] -> [T]."""
    return np.asarray(segment, dtype=np.float64) / float(n_segments)


def success_reward(success: bool, length: int) -> np.ndarray:
    """1{episode successful} on each of its ``length`` frames -> [T]."""
    return np.full(length, 1.0 if success else 0.0, dtype=np.float64)


def not_done_cost(done_frame: int | None, length: int) -> np.ndarray:
    """-1 on the frames before ``done_frame`` (the task not yet done), 0 from it; -1 on every
    frame when None (never done) -> [T]. Its return with gamma = 1 is minus the time to success."""
    out = np.full(length, -1.0, dtype=np.float64)
    if done_frame is not None:
        out[done_frame:] = 0.0
    return out
