"""Which dataset keys feed which reward components, and the labeller's work on one episode.

This is the part of labelling that runs in the worker processes; it imports no torch, so that a
spawned worker starts in a fraction of a second.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from arfm.data.episodes import DatasetError, DatasetMeta, open_dataset, read_episode
from arfm.rewards.components import COMPONENTS
from arfm.rewards.config import LabelConfig
from arfm.rewards.episode import EpisodeInputs, done_frame, label_episode

if TYPE_CHECKING:  # the worker needs no scipy: profiles are only passed through
    from arfm.rewards.profiles import Collection

ACTION_KEY = "action"
STATE_KEY = "observation.state"
SUCCESS_KEY = "next.success"
PROFILE_KEY = "corruption_profile"
MIN_EPISODE_LENGTH = 3  # the acceleration terms difference three frames


@dataclass(frozen=True)
class Layout:
    """Default keys of a dataset family; the first candidate present wins."""

    name: str
    camera_main: tuple[str, ...]
    camera_wrist: tuple[str, ...]
    joints: tuple[str, ...]


LAYOUTS: tuple[Layout, ...] = (
    Layout(
        "metaworld",
        camera_main=("observation.images.corner",),
        camera_wrist=("observation.images.gripperPOV",),
        joints=("observation.joints",),
    ),
    # LeRobot's LIBERO env and HuggingFaceVLA/libero name the wrist view image2; other ports
    # call it wrist_image.
    Layout(
        "libero",
        camera_main=("observation.images.image",),
        camera_wrist=("observation.images.image2", "observation.images.wrist_image"),
        joints=(STATE_KEY,),
    ),
)
GENERIC_LAYOUT = Layout("generic", (), (), ())


@dataclass(frozen=True)
class ResolvedInputs:
    """The dataset keys labelling reads, and why each left-out component is left out."""

    layout: str
    camera_main: str | None
    camera_wrist: str | None
    joints: str | None
    state: str | None
    """Checked for NaN and inf (it is the policy's input), not used by a component otherwise."""
    success: str | None
    """``collection``, ``all``, a dataset column, or None (no success component)."""
    profile: str | None
    """The per-frame corruption profile column, when the dataset has one."""
    success_time: str | None
    """The per-frame success column (next.success) that dates a success, when the dataset has one."""
    gripper_dim: int
    """The action dimension of the gripper command (non-negative)."""
    missing: Mapping[str, str]
    """Left-out component -> reason."""

    def columns(self) -> list[str]:
        """The dataset columns an episode is read with."""
        keys = [ACTION_KEY, "frame_index", "task_index", self.state, self.joints]
        keys += [self.camera_main, self.camera_wrist, self.profile, self.success_time]
        if self.success not in (None, "collection", "all"):
            keys.append(self.success)
        return list(dict.fromkeys(k for k in keys if k is not None))

    def as_dict(self) -> dict:
        return {
            "layout": self.layout,
            "camera_main": self.camera_main,
            "camera_wrist": self.camera_wrist,
            "joints": self.joints,
            "state": self.state,
            "action": ACTION_KEY,
            "success": self.success,
            "corruption_profile": self.profile,
            "success_time": self.success_time,
            "gripper_dim": self.gripper_dim,
        }


def detect_layout(meta: DatasetMeta) -> Layout:
    """The first layout of :data:`LAYOUTS` whose main camera the dataset has, else generic."""
    for layout in LAYOUTS:
        if any(k in meta.features for k in layout.camera_main):
            return layout
    return GENERIC_LAYOUT


def _resolve_key(
    meta: DatasetMeta, option: str, requested: str | None, candidates: Sequence[str], camera: bool
) -> tuple[str | None, str | None]:
    """(key, None) or (None, why it is missing) for one input role; raises on an unknown key."""
    if requested is None:
        return None, f"disabled by --{option} none"
    if requested == "auto":
        for key in candidates:
            if key in meta.features:
                return key, None
        shown = ", ".join(candidates) if candidates else "no default for this layout"
        return None, f"the dataset has no {option} key ({shown}); pass --{option} KEY"
    if requested not in meta.features:
        raise DatasetError(
            f"--{option}: unknown key {requested!r}; the dataset has {sorted(meta.features)}"
        )
    dtype = meta.features[requested]["dtype"]
    if camera and dtype not in ("image", "video"):
        raise DatasetError(f"--{option}: key {requested!r} is not a camera (dtype {dtype})")
    if not camera and (
        dtype in ("image", "video", "string") or len(meta.features[requested]["shape"]) != 1
    ):
        raise DatasetError(f"--{option}: key {requested!r} is not a vector feature [D]")
    return requested, None


def _resolve_success(
    meta: DatasetMeta, requested: str | None, collection: Collection | None
) -> tuple[str | None, str | None]:
    """(source, None) or (None, why there is none): collection, all, or a column."""
    if requested is None:
        return None, "disabled by --success none"
    if requested == "all":
        return "all", None
    if requested != "auto":
        if requested not in meta.features:
            raise DatasetError(
                f"--success: unknown key {requested!r}; the dataset has {sorted(meta.features)}"
            )
        return requested, None
    if collection is not None and all(
        collection.episodes.get(ep.episode_index) is not None
        and collection.episodes[ep.episode_index].success is not None
        for ep in meta.episodes
    ):
        return "collection", None
    if SUCCESS_KEY in meta.features:
        return SUCCESS_KEY, None
    return None, (
        f"no success record (no {SUCCESS_KEY} column, no success in meta/arfm_collection.json); "
        "pass --success all for demonstration-only data"
    )


def resolve_inputs(
    meta: DatasetMeta, cfg: LabelConfig, collection: Collection | None
) -> ResolvedInputs:
    """Which keys feed which components; raises :class:`DatasetError` on unusable inputs."""
    if ACTION_KEY not in meta.features:
        raise DatasetError(f"the dataset at {meta.root} has no {ACTION_KEY!r} column")
    action_dim = int(meta.features[ACTION_KEY]["shape"][0])
    gripper_dim = cfg.segmentation.gripper_dim
    if not -action_dim <= gripper_dim < action_dim:
        raise DatasetError(
            f"key {ACTION_KEY!r}: gripper_dim {gripper_dim} is outside its {action_dim} dims"
        )
    layout = detect_layout(meta)
    main, why_main = _resolve_key(meta, "camera_main", cfg.camera_main, layout.camera_main, True)
    wrist, why_wrist = _resolve_key(
        meta, "camera_wrist", cfg.camera_wrist, layout.camera_wrist, True
    )
    joints, why_joints = _resolve_key(meta, "joints", cfg.joints, layout.joints, False)

    success, why_success = _resolve_success(meta, cfg.success, collection)
    reasons = {"camera_main": why_main, "camera_wrist": why_wrist, "joints": why_joints}
    reasons["success"] = why_success
    missing = {c.name: reasons[c.needs] for c in COMPONENTS if reasons.get(c.needs) is not None}
    return ResolvedInputs(
        layout=layout.name,
        camera_main=main,
        camera_wrist=wrist,
        joints=joints,
        state=STATE_KEY if STATE_KEY in meta.features else None,
        success=success,
        profile=PROFILE_KEY if PROFILE_KEY in meta.features else None,
        success_time=SUCCESS_KEY if SUCCESS_KEY in meta.features else None,
        gripper_dim=gripper_dim % action_dim,
        missing=missing,
    )


@dataclass(frozen=True, eq=False)
class EpisodeLabels:
    """The labels of one episode of T frames, as a worker returns them."""

    episode_index: int
    index: np.ndarray
    """[T] global frame indices."""
    frame_index: np.ndarray
    task_index: np.ndarray
    segment: np.ndarray
    """[T] 1-based sub-goal segment."""
    n_segments: int
    components: Mapping[str, np.ndarray]
    """Component -> [T] float64, table order."""
    success: bool | None
    profile: int | None
    """The episode's corruption profile (first frame's), when the dataset has the column."""
    done_frame: int | None = None
    """The first frame from which the task is done; None for an episode that is not successful."""


def _check_finite(arrays: Mapping[str, np.ndarray], keys: Sequence[str], episode: int) -> None:
    for key in keys:
        values = np.asarray(arrays[key], dtype=np.float64)
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            frame = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"episode {episode}, key {key!r}: NaN or inf at frame {frame} "
                f"({int(bad.sum())} frame(s) affected)"
            )


def label_one_episode(
    meta: DatasetMeta,
    inputs: ResolvedInputs,
    cfg: LabelConfig,
    recorded_success: Mapping[int, bool] | None,
    episode_index: int,
) -> EpisodeLabels:
    """Read, check and label one episode of the dataset."""
    arrays = read_episode(meta, episode_index, inputs.columns())
    n = len(arrays["index"])
    if n < MIN_EPISODE_LENGTH:
        raise DatasetError(
            f"episode {episode_index}: {n} frame(s); labelling needs at least {MIN_EPISODE_LENGTH}"
        )
    checked = dict.fromkeys(k for k in (ACTION_KEY, inputs.state, inputs.joints) if k)
    _check_finite(arrays, list(checked), episode_index)
    if inputs.success == "collection":
        success = recorded_success[episode_index]
    elif inputs.success == "all":
        success = True
    elif inputs.success is not None:
        success = bool(np.any(np.asarray(arrays[inputs.success]) > 0))
    else:
        success = None
    success_frame = None
    if success and inputs.success_time is not None:
        hits = np.flatnonzero(np.asarray(arrays[inputs.success_time]).reshape(n, -1)[:, 0] > 0)
        success_frame = int(hits[0]) if len(hits) else None
    episode = EpisodeInputs(
        actions=arrays[ACTION_KEY],
        joints=arrays[inputs.joints] if inputs.joints else None,
        camera_main=arrays[inputs.camera_main] if inputs.camera_main else None,
        camera_wrist=arrays[inputs.camera_wrist] if inputs.camera_wrist else None,
        success=success,
        success_frame=success_frame,
    )
    components, seg = label_episode(episode, meta.fps, cfg.reward, cfg.segmentation)
    profile = (
        int(np.asarray(arrays[inputs.profile]).reshape(n, -1)[0, 0]) if inputs.profile else None
    )
    return EpisodeLabels(
        episode_index=episode_index,
        index=arrays["index"].astype(np.int64),
        frame_index=np.asarray(arrays["frame_index"]).reshape(n).astype(np.int64),
        task_index=np.asarray(arrays["task_index"]).reshape(n).astype(np.int64),
        segment=seg.segment,
        n_segments=seg.n_segments,
        components=components,
        success=success,
        profile=profile,
        done_frame=done_frame(episode),
    )


# A worker process's copy of what every job needs, set once by the pool's initializer.
_WORKER: dict = {}


def init_worker(
    root: str, inputs: ResolvedInputs, cfg: LabelConfig, recorded_success: Mapping[int, bool] | None
) -> None:
    import cv2

    from arfm.threads import worker_threads

    # One process per core already; OpenCV's and PyTorch's own threads would only compete.
    cv2.setNumThreads(1)
    worker_threads()
    _WORKER.update(
        meta=open_dataset(root), inputs=inputs, cfg=cfg, recorded_success=recorded_success
    )


def worker_job(episode_index: int) -> EpisodeLabels:
    w = _WORKER
    return label_one_episode(w["meta"], w["inputs"], w["cfg"], w["recorded_success"], episode_index)
