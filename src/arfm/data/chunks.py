"""Training samples from a LeRobotDataset held in memory: observation at t, action chunk from t.

The whole dataset (the columns a policy reads; camera frames decoded once to uint8) is loaded
into tensors, and a batch is gathered by frame position. That is what makes small-model training
on a CPU fast: no per-item decoding, no worker processes. Camera frames that would take more than
``camera_memory_gb`` (LIBERO at 256 px: about 100 GiB) are instead decoded batch by batch
(:func:`arfm.data.episodes.read_frames`); the batches are the same either way. A chunk is built exactly like
LeRobot's ``delta_timestamps`` chunks: actions t .. t+H-1 of the same episode, the steps past
the episode's end repeating its last action and flagged in ``action_is_pad`` [B, H].

Selections for the protocols: a subset of tasks (by instruction or task index), the episodes of
some recorded corruption profiles only (the oracle reference ``fm_oracle`` trains on the
``clean`` and ``pauses`` demonstrations: it knows what no real user knows), and the first k
episodes of each task (in episode order: the collector rotates corruption profiles, so the first
k episodes of a task already mix qualities). With both, the profile filter applies to the first k
(the oracle filters the same k demonstrations the other methods train on).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from arfm.core.returns import episode_starts
from arfm.data.episodes import (
    DatasetError,
    DatasetMeta,
    open_dataset,
    read_columns,
    read_episode,
    read_frames,
)


@dataclass(frozen=True)
class Selection:
    """Which part of a dataset to train on."""

    tasks: tuple[str, ...] = ()
    """Tasks to keep, by instruction or task index ('' = all tasks)."""
    episodes_per_task: int | None = None
    """k: keep the first k episodes of each task (None = all)."""
    profiles: tuple[str, ...] = ()
    """Keep the episodes whose recorded corruption profile is one of these names (() = all)."""

    def __post_init__(self) -> None:
        if self.episodes_per_task is not None and self.episodes_per_task < 1:
            raise ValueError(f"episodes_per_task must be >= 1, got {self.episodes_per_task}")


def episode_profiles(meta: DatasetMeta) -> tuple[dict[int, str], set[str]]:
    """episode_index -> the corruption profile name recorded by ``arfm collect``, and every
    profile name the collection knows (those it lists, used or not).

    Raises :class:`DatasetError` when the dataset records no profile for some episode: a
    selection by profile is an oracle that only a generated benchmark can offer.
    """
    from arfm.data.episodes import COLLECTION_FILE
    from arfm.rewards.profiles import load_collection

    collection = load_collection(meta.root)
    names = {}
    for ep in meta.episodes:
        record = collection.episodes.get(ep.episode_index) if collection else None
        name = record.profile_name if record else None
        if name is None and record is not None and record.profile_index is not None:
            name = collection.profile_names.get(record.profile_index)
        if name is None:
            raise DatasetError(
                f"{meta.root}: episode {ep.episode_index} has no recorded corruption profile "
                f"({COLLECTION_FILE}, written by `arfm collect`); selecting by profile (the "
                "fm_oracle reference, --data.profiles) needs a dataset that records them"
            )
        names[ep.episode_index] = name
    return names, set(names.values()) | set(collection.profile_names.values())


def select_episodes(
    meta: DatasetMeta, index: np.ndarray, task_index: np.ndarray, sel: Selection
) -> list[int]:
    """Episode indices kept by ``sel``; ``index``, ``task_index`` per frame [N], index order."""
    first_frame = {ep.episode_index: ep.from_index for ep in meta.episodes}
    start_of = np.searchsorted(index, list(first_frame.values()))
    ep_task = {e: int(task_index[s]) for e, s in zip(first_frame, start_of, strict=True)}
    wanted: set[int] | None = None
    if sel.tasks:
        by_text = {text: i for i, text in meta.tasks.items()}
        wanted = set()
        for t in sel.tasks:
            if t.isdigit() and int(t) in meta.tasks:
                wanted.add(int(t))
            elif t in by_text:
                wanted.add(by_text[t])
            else:
                raise ValueError(
                    f"task {t!r} is not in the dataset; its tasks are: "
                    + "; ".join(f"{i}: {s}" for i, s in sorted(meta.tasks.items()))
                )
    profile_of = None
    if sel.profiles:
        from arfm.envs.profiles import CORRUPTION_PROFILES

        profile_of, known = episode_profiles(meta)
        known |= {p.name for p in CORRUPTION_PROFILES}
        unknown = sorted(set(sel.profiles) - known)
        if unknown:
            raise ValueError(
                f"unknown corruption profiles {unknown}; the dataset's: {sorted(known)}"
            )
    # The first k of each task, then (the oracle filter) those of the wanted profiles: the
    # filter sees the same k demonstrations as every other method.
    kept, count, oracle = [], {}, {}
    for ep in meta.episodes:
        task = ep_task[ep.episode_index]
        if wanted is not None and task not in wanted:
            continue
        n = count.get(task, 0)
        if sel.episodes_per_task is not None and n >= sel.episodes_per_task:
            continue
        count[task] = n + 1
        if profile_of is not None and profile_of[ep.episode_index] not in sel.profiles:
            continue
        oracle[task] = oracle.get(task, 0) + 1
        kept.append(ep.episode_index)
    if profile_of is not None:
        tasks = wanted if wanted is not None else set(ep_task.values())
        empty = sorted(meta.tasks[t] for t in tasks if t not in oracle)
        if empty:
            among = (
                f" among their first {sel.episodes_per_task}"
                if sel.episodes_per_task is not None
                else ""
            )
            raise ValueError(
                f"no episode of profile {', '.join(sel.profiles)}{among} for the tasks {empty}: "
                "collect more episodes per task"
                + (" or take a larger k" if sel.episodes_per_task is not None else "")
            )
    if sel.episodes_per_task is not None:
        short = {meta.tasks[t]: n for t, n in count.items() if n < sel.episodes_per_task}
        if short:
            raise ValueError(
                f"episodes_per_task={sel.episodes_per_task} but some tasks have fewer episodes: {short}"
            )
    return kept


class FrameStore:
    """The frames of a dataset selection as tensors, and the batches a policy trains on."""

    def __init__(
        self,
        root: str | Path,
        keys: Sequence[str],
        horizon: int,
        selection: Selection | None = None,
        progress: bool = True,
        camera_memory_gb: float = float("inf"),
    ):
        self.meta = open_dataset(root)
        self.horizon = horizon
        meta = self.meta
        if "action" not in meta.features:
            raise DatasetError(f"{root}: the dataset has no 'action' column")
        missing = [k for k in keys if k not in meta.features]
        if missing:
            raise DatasetError(
                f"{root}: the policy reads {missing}, which the dataset lacks "
                f"(it has {sorted(meta.features)})"
            )
        cams = [k for k in keys if k in meta.camera_keys]
        low = [k for k in dict.fromkeys([*keys, "action"]) if k not in cams]
        cols = read_columns(meta, ["episode_index", "task_index", *low])
        kept = select_episodes(meta, cols["index"], cols["task_index"], selection or Selection())
        mask = np.isin(cols["episode_index"], kept)
        if not mask.any():
            raise DatasetError(f"{root}: the selection keeps no frames")
        self.data: dict[str, torch.Tensor] = {}
        for k in low:
            arr = cols[k][mask].astype(np.float32)
            if not np.isfinite(arr).all():
                raise DatasetError(f"{root}: column {k!r} holds NaN or inf")
            self.data[k] = torch.from_numpy(arr.reshape(arr.shape[0], -1))
        self.index = torch.from_numpy(cols["index"][mask].astype(np.int64))
        self.episode_index = torch.from_numpy(cols["episode_index"][mask].astype(np.int64))
        self.task_index = torch.from_numpy(cols["task_index"][mask].astype(np.int64))
        self.episodes = kept
        # Image shapes are [H, W, 3] in LeRobot's convention, [3, H, W] in some older datasets.
        self.image_sizes = {
            k: int(s[1] if s[0] == 3 else s[0])
            for k, s in ((k, meta.features[k]["shape"]) for k in cams)
        }
        frame_bytes = sum(int(np.prod(meta.features[k]["shape"])) for k in cams)
        self.cameras_in_memory = len(self.index) * frame_bytes <= camera_memory_gb * 2**30
        for k in cams if self.cameras_in_memory else ():
            frames = [
                read_episode(meta, e, [k])[k]
                for e in tqdm(kept, desc=f"decoding {k}", disable=not progress, leave=False)
            ]
            self.data[k] = torch.from_numpy(np.concatenate(frames))  # uint8 [N, S, S, 3]
        # Last position of each frame's episode (frames are contiguous per episode).
        starts = episode_starts(self.episode_index)
        ends = torch.nonzero(torch.cat([starts[1:], torch.tensor([True])])).flatten()
        self.episode_end = ends[torch.cumsum(starts.long(), 0) - 1]
        self.camera_keys = tuple(cams)

    def __len__(self) -> int:
        return len(self.index)

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """Mean and std of each low-dimensional column over the selected frames."""
        out = {}
        for k, v in self.data.items():
            if k in self.camera_keys:
                continue
            v64 = v.double()
            out[k] = {"mean": v64.mean(0).tolist(), "std": v64.std(0, unbiased=False).tolist()}
        return out

    def batch(self, rows: torch.Tensor) -> dict:
        """The training batch at frame positions ``rows`` [B] (not global indices)."""
        steps = rows[:, None] + torch.arange(self.horizon)[None, :]  # [B, H]
        end = self.episode_end[rows][:, None]
        is_pad = steps > end
        steps = torch.minimum(steps, end)
        out: dict = {"action": self.data["action"][steps], "action_is_pad": is_pad}
        for k, v in self.data.items():
            if k == "action":
                continue
            out[k] = v[rows] if k not in self.camera_keys else v[rows].permute(0, 3, 1, 2)
        if not self.cameras_in_memory:
            from concurrent.futures import ThreadPoolExecutor

            index = self.index[rows].numpy()
            with ThreadPoolExecutor(len(self.camera_keys)) as pool:  # the decoders drop the GIL
                frames = pool.map(lambda k: read_frames(self.meta, k, index), self.camera_keys)
                for k, f in zip(self.camera_keys, frames, strict=True):
                    out[k] = torch.from_numpy(f).permute(0, 3, 1, 2)
        out["index"] = self.index[rows]
        out["task_index"] = self.task_index[rows]
        out["task"] = [self.meta.tasks[int(t)] for t in out["task_index"]]
        return out
