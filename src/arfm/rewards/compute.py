"""The labels of every frame: each episode's components, in parallel worker processes, then the
dataset-wide steps of the preset, the reward, the return-to-go and the advantage.

1. Episodes (spawned workers, :mod:`arfm.rewards.inputs`): each episode's columns are read in
   bulk, checked (finite actions, state and joints), segmented into sub-goals and turned into
   per-frame component values (:mod:`arfm.rewards.episode`).
2. The preset's steps over the whole dataset (:func:`arfm.rewards.presets.dataset_components`).
3. r_t = sum_c w_c r_t^c over the components used; G_t by :func:`arfm.core.returns.return_to_go`;
   R* by :func:`arfm.core.returns.leave_one_out_advantage` within the group (task, suite or all).

Everything that can be checked before the episodes are labelled (the floor, episode lengths,
suites, the success file) is checked first, and the table is checked as training reads it
(float32) before anything is written.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import torch
from tqdm.auto import tqdm

from arfm.core.returns import episode_starts, leave_one_out_advantage, return_to_go
from arfm.data.episodes import DatasetError, DatasetMeta
from arfm.rewards import presets
from arfm.rewards.components import COMPONENTS, weighted_sum
from arfm.rewards.config import LabelConfig
from arfm.rewards.inputs import (
    MIN_EPISODE_LENGTH,
    EpisodeLabels,
    ResolvedInputs,
    floor_error,
    init_worker,
    label_one_episode,
    read_success_file,
    worker_job,
)
from arfm.threads import claim

if TYPE_CHECKING:
    from arfm.rewards.profiles import Collection


@dataclass(frozen=True, eq=False)
class FrameLabels:
    """The labels of every frame, the episodes concatenated in the dataset's order."""

    table: pa.Table
    """The label table, one row per frame, ascending ``index``."""
    episodes: Sequence[EpisodeLabels]
    """Each episode's labels as its worker returned them."""
    used: list[str]
    """The components used (table order); the others' inputs are missing."""
    components: Mapping[str, np.ndarray]
    """Component -> [N], as the table holds it (after the preset's dataset-wide steps)."""
    episode_index: np.ndarray
    """[N] each frame's episode."""
    first: np.ndarray
    """[E] where each episode starts."""
    rtg: np.ndarray
    advantage: np.ndarray
    preset: dict
    """What the preset measured on the dataset (``arfm_labels.json``'s ``preset``)."""

    @property
    def n_frames(self) -> int:
        return self.table.num_rows


def check_labellable(meta: DatasetMeta, inputs: ResolvedInputs, cfg: LabelConfig) -> None:
    """Raise DatasetError where the reward would see no observation (unless ``allow_missing``)
    or an episode is too short to label."""
    if inputs.sees_no_observation() and not cfg.allow_missing:
        raise DatasetError(floor_error(inputs))
    for ep in meta.episodes:
        if ep.length < MIN_EPISODE_LENGTH:
            raise DatasetError(
                f"episode {ep.episode_index}: {ep.length} frame(s); labelling needs at least "
                f"{MIN_EPISODE_LENGTH}"
            )


def episode_suites(meta: DatasetMeta, collection: Collection | None) -> dict[int, str]:
    """episode_index -> suite, from the collection file; raises for an episode without one."""
    suites = {}
    for ep in meta.episodes:
        record = collection.episodes.get(ep.episode_index) if collection else None
        if record is None or record.suite is None:
            raise DatasetError(
                f"episode {ep.episode_index}: --group suite needs its suite in "
                "meta/arfm_collection.json (episodes[].suite or a top-level suite); "
                "use --group task or --group all"
            )
        suites[ep.episode_index] = record.suite
    return suites


def recorded_success(
    meta: DatasetMeta, inputs: ResolvedInputs, cfg: LabelConfig, collection: Collection | None
) -> dict[int, bool] | None:
    """episode_index -> success as recorded: the success file's, else the collection's."""
    if inputs.success == "file":
        return read_success_file(cfg.success_file, meta)
    return {e: r.success for e, r in collection.episodes.items()} if collection else None


def group_index(
    group: str, episode_index: np.ndarray, task_index: np.ndarray, suites: Mapping[int, str] | None
) -> np.ndarray:
    """The advantage group [N] of every frame: its task, its suite, or 0 for all."""
    if group == "task":
        return task_index
    if group == "all":
        return np.zeros_like(task_index)
    code = {s: i for i, s in enumerate(sorted(set(suites.values())))}
    return np.array([code[suites[int(e)]] for e in episode_index], dtype=np.int64)


def label_episodes(
    meta: DatasetMeta,
    inputs: ResolvedInputs,
    cfg: LabelConfig,
    success: Mapping[int, bool] | None,
) -> list[EpisodeLabels]:
    """Every episode's labels, in the dataset's order; the first failure stops the others."""
    bar = tqdm(total=meta.total_frames, unit="frame", desc="arfm label", disable=not cfg.progress)
    n_workers = min(cfg.workers, len(meta.episodes))
    results: dict[int, EpisodeLabels] = {}
    try:
        if n_workers <= 1:
            for ep in meta.episodes:
                results[ep.episode_index] = label_one_episode(
                    meta, inputs, cfg, success, ep.episode_index
                )
                bar.update(ep.length)
        else:
            claim(n_workers)  # a training started beside it leaves these cores alone
            pool = ProcessPoolExecutor(
                max_workers=n_workers,
                mp_context=mp.get_context("spawn"),
                initializer=init_worker,
                initargs=(str(meta.root), inputs, cfg, success),
            )
            try:
                futures = [pool.submit(worker_job, ep.episode_index) for ep in meta.episodes]
                for fut in as_completed(futures):
                    res = fut.result()  # re-raises a worker's error here
                    results[res.episode_index] = res
                    bar.update(len(res.index))
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        bar.close()
    return [results[ep.episode_index] for ep in meta.episodes]


def label_frames(
    meta: DatasetMeta,
    inputs: ResolvedInputs,
    cfg: LabelConfig,
    success: Mapping[int, bool] | None,
    suites: Mapping[int, str] | None,
) -> FrameLabels:
    """The labels of every frame of the dataset (steps 1 to 3 of the module docstring)."""
    episodes = label_episodes(meta, inputs, cfg, success)
    used = [c.name for c in COMPONENTS if c.name not in inputs.missing]
    episode_index = np.concatenate([np.full(len(e.index), e.episode_index) for e in episodes])
    task_index = np.concatenate([e.task_index for e in episodes])
    first = episode_starts(torch.from_numpy(episode_index)).nonzero().flatten().numpy()
    groups = group_index(cfg.group, episode_index, task_index, suites)
    values = {c: np.concatenate([e.components[c] for e in episodes]) for c in used}
    components, preset = presets.dataset_components(cfg, values, episodes, first, groups)
    reward = weighted_sum(components)
    rtg = return_to_go(
        torch.from_numpy(reward), torch.from_numpy(episode_index), cfg.gamma, cfg.rtg_normalization
    ).numpy()
    advantage = leave_one_out_advantage(
        torch.from_numpy(rtg), torch.from_numpy(groups), cfg.standardize
    ).numpy()
    table = pa.table(
        {
            "index": np.concatenate([e.index for e in episodes]),
            "episode_index": episode_index.astype(np.int64),
            "frame_index": np.concatenate([e.frame_index for e in episodes]),
            "task_index": task_index,
            "segment": np.concatenate([e.segment for e in episodes]),
            **components,
            "reward": reward,
            "rtg": rtg,
            "advantage": advantage,
        }
    )
    check_trainable(table, episode_index)
    return FrameLabels(
        table=table,
        episodes=episodes,
        used=used,
        components=components,
        episode_index=episode_index,
        first=first,
        rtg=rtg,
        advantage=advantage,
        preset=preset,
    )


def check_trainable(table: pa.Table, episode_index: np.ndarray) -> None:
    """Raise DatasetError, before anything is written, where a float column is not finite in
    float32 (what training reads: a value finite in float64 may overflow there), naming the
    column and the episode."""
    for name in ("reward", "rtg", "advantage"):
        with np.errstate(over="ignore", invalid="ignore"):
            bad = ~np.isfinite(table.column(name).to_numpy().astype(np.float32))
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"column {name} is not finite in float32 in episode {int(episode_index[first])} "
                f"({int(bad.sum())} frame(s)): check that episode's actions, state and joints "
                "for values far outside the robot's range"
            )
