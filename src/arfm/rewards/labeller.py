"""Label every frame of a LeRobotDataset: the dense reward, return-to-go and advantage (docs/rewards.md, docs/algorithm.md).

1. Inputs (:mod:`arfm.rewards.inputs`): the layout is detected from the dataset's keys
   (Meta-World as written by ``arfm collect``, LIBERO as ported to LeRobot) and gives the default
   camera and joint keys; any other dataset gets them from its features (camera names, action
   names); an ``auto`` gripper threshold is measured on the dataset's actions. A component whose
   input is missing is left out and reported, its weight is not given to the others; a run whose
   reward would see no observation (no camera, no joints) stops unless ``allow_missing``.
2. Episodes, in parallel worker processes (spawn): each episode's columns are read in bulk
   (:mod:`arfm.data.episodes`), checked (finite actions, state and joints), segmented into sub-goals
   and turned into per-frame components (:mod:`arfm.rewards.episode`).
3. r_t = sum_c w_c r_t^c over the components used; G_t by :func:`arfm.core.returns.return_to_go`;
   R* by :func:`arfm.core.returns.leave_one_out_advantage` within the group (task, suite or all).
4. Outputs in the dataset root: ``arfm_labels.parquet`` (atomic), ``arfm_labels.json`` (summary),
   ``arfm_plots/*.png``. Any bad input stops the run before anything is written.

Decisions: ``group = suite`` needs suite names from ``meta/arfm_collection.json`` and is an error
without them (treating it as ``all`` would silently change what the advantages compare). LIBERO's
LeRobot layout has no joint positions; its 8-dim ``observation.state`` (end-effector position,
axis-angle, gripper fingers) stands in for them, so the joint terms measure end-effector motion.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch
from tqdm.auto import tqdm

from arfm import __version__
from arfm.config import to_dict
from arfm.core.returns import episode_starts, leave_one_out_advantage, return_to_go
from arfm.data.episodes import DatasetError, DatasetMeta, open_dataset
from arfm.data.labels import LABELS_FILE, dataset_fingerprint, write_labels, write_summary
from arfm.io import check_writable
from arfm.locks import OutputLock
from arfm.rewards import presets
from arfm.rewards.components import COMPONENTS, WEIGHTS, shrunk_size, weighted_sum
from arfm.rewards.config import LabelConfig
from arfm.rewards.inputs import (
    MIN_EPISODE_LENGTH,
    EpisodeLabels,
    ResolvedInputs,
    floor_error,
    init_worker,
    label_one_episode,
    read_success_file,
    resolve_inputs,
    worker_job,
)
from arfm.rewards.profiles import Collection, load_collection, ranking
from arfm.threads import claim

PLOTS_DIR = "arfm_plots"
DEFAULT_CONFIG = LabelConfig()


def _label_episodes(
    meta: DatasetMeta,
    inputs: ResolvedInputs,
    cfg: LabelConfig,
    recorded_success: Mapping[int, bool] | None,
) -> list[EpisodeLabels]:
    """Every episode's labels, in the dataset's order; the first failure stops the others."""
    bar = tqdm(total=meta.total_frames, unit="frame", desc="arfm label", disable=not cfg.progress)
    n_workers = min(cfg.workers, len(meta.episodes))
    results: dict[int, EpisodeLabels] = {}
    try:
        if n_workers <= 1:
            for ep in meta.episodes:
                results[ep.episode_index] = label_one_episode(
                    meta, inputs, cfg, recorded_success, ep.episode_index
                )
                bar.update(ep.length)
        else:
            claim(n_workers)  # a training started beside it leaves these cores alone
            pool = ProcessPoolExecutor(
                max_workers=n_workers,
                mp_context=mp.get_context("spawn"),
                initializer=init_worker,
                initargs=(str(meta.root), inputs, cfg, recorded_success),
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


@dataclass(frozen=True, eq=False)
class LabelResult:
    """What a labelling run produced."""

    table: pa.Table
    """The label table, one row per frame, ascending ``index``."""
    summary: dict
    """The JSON summary."""
    paths: Mapping[str, Path]
    """labels / summary / plot name -> file written."""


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


def profiles_of(
    episodes: Sequence[EpisodeLabels], collection: Collection | None
) -> dict[int, tuple[str, int | None]]:
    """episode_index -> (profile name, quality rank or None), for the episodes with a profile.

    The profile comes from the collection record, else from the ``corruption_profile`` column;
    its name and rank from the record, else from the collection's profile list.
    """
    out = {}
    for e in episodes:
        record = collection.episodes.get(e.episode_index) if collection else None
        index = record.profile_index if record and record.profile_index is not None else e.profile
        name = record.profile_name if record else None
        rank = record.quality_rank if record else None
        if collection is not None and index is not None:
            name = name if name is not None else collection.profile_names.get(index)
            rank = rank if rank is not None else collection.profile_ranks.get(index)
        if index is None and name is None:
            continue
        out[e.episode_index] = (name if name is not None else f"profile {index}", rank)
    return out


def label_dataset(
    root: str | Path,
    cfg: LabelConfig = DEFAULT_CONFIG,
    repo_id: str | None = None,
    on_inputs: Callable[[ResolvedInputs], None] | None = None,
) -> LabelResult:
    """Label every frame of the LeRobotDataset at ``root`` and write the outputs there.

    Everything that can be checked before the work starts (keys, the floor, the success file,
    episode lengths, suites) is checked first; a bad episode found while labelling stops the run
    before anything is written. ``on_inputs`` sees the resolved keys before the floor is checked
    (``arfm label`` prints them and the left-out components).
    """
    meta = open_dataset(root)  # a missing or broken dataset is reported as such, first
    check_writable(meta.root, LABELS_FILE)
    if cfg.plots:  # checked now, not after the labels are written
        check_writable(meta.root / PLOTS_DIR, "the label plots")
    with OutputLock(meta.root, "arfm label", file=True):
        return _label_dataset(meta, cfg, repo_id, on_inputs)


def _label_dataset(meta, cfg: LabelConfig, repo_id: str | None, on_inputs) -> LabelResult:
    from arfm.rewards import plots

    started = time.perf_counter()
    collection = load_collection(meta.root)
    inputs = resolve_inputs(meta, cfg, collection)
    if on_inputs is not None:
        on_inputs(inputs)
    if inputs.sees_no_observation() and not cfg.allow_missing:
        raise DatasetError(floor_error(inputs))
    for ep in meta.episodes:
        if ep.length < MIN_EPISODE_LENGTH:
            raise DatasetError(
                f"episode {ep.episode_index}: {ep.length} frame(s); labelling needs at least "
                f"{MIN_EPISODE_LENGTH}"
            )
    suites = episode_suites(meta, collection) if cfg.group == "suite" else None

    if inputs.success == "file":
        recorded_success = read_success_file(cfg.success_file, meta)
    else:
        recorded_success = (
            {e: r.success for e, r in collection.episodes.items()} if collection else None
        )
    episodes = _label_episodes(meta, inputs, cfg, recorded_success)
    used = [c.name for c in COMPONENTS if c.name not in inputs.missing]
    index = np.concatenate([e.index for e in episodes])
    episode_index = np.concatenate([np.full(len(e.index), e.episode_index) for e in episodes])
    task_index = np.concatenate([e.task_index for e in episodes])
    first = episode_starts(torch.from_numpy(episode_index)).nonzero().flatten().numpy()
    groups = group_index(cfg.group, episode_index, task_index, suites)
    values = {c: np.concatenate([e.components[c] for e in episodes]) for c in used}
    components, preset_summary = presets.dataset_components(cfg, values, episodes, first, groups)

    reward = weighted_sum(components)
    rtg = return_to_go(
        torch.from_numpy(reward), torch.from_numpy(episode_index), cfg.gamma, cfg.rtg_normalization
    ).numpy()
    advantage = leave_one_out_advantage(
        torch.from_numpy(rtg), torch.from_numpy(groups), cfg.standardize
    ).numpy()

    table = pa.table(
        {
            "index": index,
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
    _check_trainable(table, episode_index)
    fingerprint = dataset_fingerprint(meta)
    returns = {int(episode_index[i]): float(rtg[i]) for i in first}
    lengths = np.diff(np.r_[first, len(index)])
    mean_advantage = dict(
        zip(episode_index[first].tolist(), np.add.reduceat(advantage, first) / lengths, strict=True)
    )
    tasks = {
        e.episode_index: meta.tasks.get(int(e.task_index[0]), str(e.task_index[0]))
        for e in episodes
    }
    profiles = profiles_of(episodes, collection)
    ranks = {ep: rank for ep, (_, rank) in profiles.items() if rank is not None}
    ranked = ranking(
        mean_advantage,
        tasks,
        ranks,
        {e.episode_index: e.success for e in episodes},
        {e.episode_index: len(e.index) for e in episodes},
    )

    summary = {
        "dataset": str(meta.root),
        "repo_id": repo_id,
        "fingerprint": fingerprint,
        "n_episodes": len(episodes),
        "n_frames": len(index),
        "fps": meta.fps,
        "inputs": inputs.as_dict(),
        "images": _compared_sizes(meta, inputs, cfg.reward.image_size),
        "preset": preset_summary,
        "components": {
            "used": used,
            "missing": dict(inputs.missing),
            "weights": dict(WEIGHTS),
            "weight_used": float(sum(WEIGHTS[c] for c in used)),
            "contribution": _contributions(components, first),
        },
        "segments_per_episode": _stats([e.n_segments for e in episodes]),
        "groups": {"kind": cfg.group, "suites": sorted(set(suites.values())) if suites else None},
        "returns": {
            "statistic": "G_0, the return-to-go at each episode's first frame",
            "per_task": _per_task(episodes, returns, tasks),
        },
        **_profile_summary(episodes, returns, tasks, profiles),
        "ranking": {
            "statistic": "per-episode mean of the advantage column (standardised unless --standardize false; the ranks within a task are the same)",
            "meaning": {
                "rho_rank": "Spearman rho(score, profile quality rank); < 0 = worse profiles score lower",
                "auc_success": "P(a successful episode scores above a failed one of its task)",
                "rho_length_success": "Spearman rho(score, length) over successful episodes; < 0 = shorter scores higher",
            },
            **ranked,
        },
        **_env_ranking(episodes, tasks, ranks, collection),
        "config": to_dict(cfg),
    }
    elapsed = time.perf_counter() - started
    summary["timing"] = {"seconds": elapsed, "frames_per_s": len(index) / elapsed}

    paths = {
        "labels": write_labels(
            meta.root,
            table,
            {
                "arfm_version": __version__,
                "fingerprint": fingerprint,
                "n_frames": len(index),
                "components": used,
                "weights": {c: WEIGHTS[c] for c in used},
                "inputs": inputs.as_dict(),
                "config": to_dict(cfg),
            },
        )
    }
    paths["summary"] = write_summary(meta.root, _json_safe(summary))
    if cfg.plots:
        paths.update(
            plots.write_plots(
                meta.root / PLOTS_DIR,
                table,
                used,
                returns,
                tasks,
                profiles,
                cfg.plot_episodes,
                mean_advantage,
                {e.episode_index: e.success for e in episodes},
                ranked,
            )
        )
    return LabelResult(table=table, summary=summary, paths=paths)


def _compared_sizes(meta: DatasetMeta, inputs: ResolvedInputs, side: int | None) -> dict:
    """camera key -> its native and compared [height, width] (``--reward.image_size``)."""
    out = {}
    for key in dict.fromkeys(k for k in (inputs.camera_main, inputs.camera_wrist) if k):
        spec = meta.features[key]
        names, shape = list(spec.get("names") or []), spec["shape"]
        at = (
            [names.index(n) for n in ("height", "width")]
            if {"height", "width"} <= set(names)
            else [0, 1]
        )
        h, w = int(shape[at[0]]), int(shape[at[1]])
        out[key] = {"native": [h, w], "compared": list(shrunk_size(h, w, side))}
    return {"image_size": side, "cameras": out}


def _check_trainable(table: pa.Table, episode_index: np.ndarray) -> None:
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


def _stats(values) -> dict:
    v = np.asarray(values, dtype=np.float64)
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "min": float(v.min()),
        "max": float(v.max()),
    }


def _contributions(components: Mapping[str, np.ndarray], first: np.ndarray) -> dict:
    """What moves an episode's reward sum: per component, mean and std over episodes of
    sum_t w_c r_t^c. ``first`` [E]: where each episode starts in the concatenated arrays."""
    per_component = {}
    for c, values in components.items():
        per_episode = np.add.reduceat(WEIGHTS[c] * values, first)
        per_component[c] = {"mean": float(per_episode.mean()), "std": float(per_episode.std())}
    return {
        "statistic": "sum over an episode's frames of w_c * r_t^c; mean and std over episodes",
        "per_component": per_component,
    }


def _episode_stats(episodes: Sequence[EpisodeLabels], returns: Mapping[int, float]) -> dict:
    succ = [e.success for e in episodes if e.success is not None]
    return {
        "n_episodes": len(episodes),
        "success_rate": float(np.mean(succ)) if succ else None,
        "length": _stats([len(e.index) for e in episodes]),
        "return": _stats([returns[e.episode_index] for e in episodes]),
    }


def _per_task(
    episodes: Sequence[EpisodeLabels], returns: Mapping[int, float], tasks: Mapping[int, str]
) -> dict:
    out = {}
    for task in sorted(set(tasks.values())):
        eps = [e for e in episodes if tasks[e.episode_index] == task]
        out[task] = {"task_index": int(eps[0].task_index[0]), **_episode_stats(eps, returns)}
    return out


def _profile_summary(
    episodes: Sequence[EpisodeLabels],
    returns: Mapping[int, float],
    tasks: Mapping[int, str],
    profiles: Mapping[int, tuple[str, int | None]],
) -> dict:
    """Per task and profile (best rank first): episodes, success, length, return. {} without
    profiles."""
    if not profiles:
        return {}
    rank_of = {name: rank for name, rank in profiles.values()}
    per_task = {}
    for task in sorted(set(tasks[ep] for ep in profiles)):
        eps = [
            e for e in episodes if e.episode_index in profiles and tasks[e.episode_index] == task
        ]
        names = sorted(
            {profiles[e.episode_index][0] for e in eps},
            key=lambda n: (rank_of[n] is None, rank_of[n] or 0, n),
        )
        per_task[task] = {
            name: {
                "quality_rank": rank_of[name],
                **_episode_stats([e for e in eps if profiles[e.episode_index][0] == name], returns),
            }
            for name in names
        }
    return {"profiles": per_task}


def _env_ranking(
    episodes: Sequence[EpisodeLabels],
    tasks: Mapping[int, str],
    ranks: Mapping[int, int],
    collection: Collection | None,
) -> dict:
    """The same ranking of the environment's own return of each episode, when the collector
    recorded it, for comparison with ours; {} otherwise."""
    env = {e: r.env_return for e, r in collection.episodes.items()} if collection else {}
    if not all(env.get(e.episode_index) is not None for e in episodes):
        return {}
    scores = {e.episode_index: env[e.episode_index] for e in episodes}
    outcome = {e.episode_index: e.success for e in episodes}
    lengths = {e.episode_index: len(e.index) for e in episodes}
    return {"ranking_env_return": ranking(scores, tasks, ranks, outcome, lengths)}


def _json_safe(x):
    """NaN and inf (JSON has neither) as None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x
