"""The record written beside the labels (``arfm_labels.json``): what was labelled with which
inputs, what the preset measured, each component's contribution, returns per task and per
corruption profile, and how well the per-episode advantages rank the episodes (docs/rewards.md).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from arfm.config import to_dict
from arfm.data.episodes import DatasetMeta
from arfm.rewards.components import WEIGHTS, shrunk_size
from arfm.rewards.compute import FrameLabels
from arfm.rewards.config import LabelConfig
from arfm.rewards.inputs import EpisodeLabels, ResolvedInputs
from arfm.rewards.profiles import Collection, ranking


@dataclass(frozen=True, eq=False)
class EpisodeScores:
    """Per episode (by episode_index): what the summary reports and the plots draw."""

    returns: Mapping[int, float]
    """G_0, the return-to-go at the episode's first frame."""
    mean_advantage: Mapping[int, float]
    """The episode's mean advantage: its score in the ranking."""
    tasks: Mapping[int, str]
    profiles: Mapping[int, tuple[str, int | None]]
    """Profile name and quality rank, for the episodes with a profile."""
    ranks: Mapping[int, int]
    """Quality rank, for the episodes whose profile has one."""
    success: Mapping[int, bool | None]
    lengths: Mapping[int, int]
    ranked: dict
    """:func:`arfm.rewards.profiles.ranking` of ``mean_advantage``."""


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


def episode_scores(
    meta: DatasetMeta, labels: FrameLabels, collection: Collection | None
) -> EpisodeScores:
    """Each episode's return, mean advantage, task, profile and outcome, and their ranking."""
    episodes, first, episode_index = labels.episodes, labels.first, labels.episode_index
    returns = {int(episode_index[i]): float(labels.rtg[i]) for i in first}
    frames = np.diff(np.r_[first, labels.n_frames])
    mean_advantage = dict(
        zip(
            episode_index[first].tolist(),
            np.add.reduceat(labels.advantage, first) / frames,
            strict=True,
        )
    )
    tasks = {
        e.episode_index: meta.tasks.get(int(e.task_index[0]), str(e.task_index[0]))
        for e in episodes
    }
    profiles = profiles_of(episodes, collection)
    ranks = {ep: rank for ep, (_, rank) in profiles.items() if rank is not None}
    success = {e.episode_index: e.success for e in episodes}
    lengths = {e.episode_index: len(e.index) for e in episodes}
    return EpisodeScores(
        returns=returns,
        mean_advantage=mean_advantage,
        tasks=tasks,
        profiles=profiles,
        ranks=ranks,
        success=success,
        lengths=lengths,
        ranked=ranking(mean_advantage, tasks, ranks, success, lengths),
    )


def build_summary(
    meta: DatasetMeta,
    cfg: LabelConfig,
    repo_id: str | None,
    fingerprint: str,
    inputs: ResolvedInputs,
    collection: Collection | None,
    suites: Mapping[int, str] | None,
    labels: FrameLabels,
    scores: EpisodeScores,
) -> dict:
    """The summary of a labelling run (without its timing, which :func:`timing` adds)."""
    episodes, used = labels.episodes, labels.used
    return {
        "dataset": str(meta.root),
        "repo_id": repo_id,
        "fingerprint": fingerprint,
        "n_episodes": len(episodes),
        "n_frames": labels.n_frames,
        "fps": meta.fps,
        "inputs": inputs.as_dict(),
        "images": _compared_sizes(meta, inputs, cfg.reward.image_size),
        "preset": labels.preset,
        "components": {
            "used": used,
            "missing": dict(inputs.missing),
            "weights": dict(WEIGHTS),
            "weight_used": float(sum(WEIGHTS[c] for c in used)),
            "contribution": _contributions(labels.components, labels.first),
        },
        "segments_per_episode": _stats([e.n_segments for e in episodes]),
        "groups": {"kind": cfg.group, "suites": sorted(set(suites.values())) if suites else None},
        "returns": {
            "statistic": "G_0, the return-to-go at each episode's first frame",
            "per_task": _per_task(episodes, scores.returns, scores.tasks),
        },
        **_profile_summary(episodes, scores.returns, scores.tasks, scores.profiles),
        "ranking": {
            "statistic": "per-episode mean of the advantage column (standardised unless --standardize false; the ranks within a task are the same)",
            "meaning": {
                "rho_rank": "Spearman rho(score, profile quality rank); < 0 = worse profiles score lower",
                "auc_success": "P(a successful episode scores above a failed one of its task)",
                "rho_length_success": "Spearman rho(score, length) over successful episodes; < 0 = shorter scores higher",
            },
            **scores.ranked,
        },
        **_env_ranking(episodes, scores, collection),
        "warnings": label_warnings(cfg, inputs, episodes, scores.tasks, suites),
        "config": to_dict(cfg),
    }


def label_warnings(
    cfg: LabelConfig,
    inputs: ResolvedInputs,
    episodes: Sequence[EpisodeLabels],
    tasks: Mapping[int, str],
    suites: Mapping[int, str] | None,
) -> list[str]:
    """What in the labelled data makes the advantages mean less than they seem, each with its
    fix (``arfm label`` prints them; the summary keeps them).

    - An advantage group of one episode: R* centres the returns-to-go over the group's frames,
      and G_t rises through an episode (every reward is a cost), so its advantages measure only
      how near a frame is to the episode's end, and its late frames outweigh the early frames
      of good episodes of other groups in a batch.
    - A success column that no episode reaches: every episode is labelled as failed (the
      failure cost, no similarity credit in its last segment), which demonstrations that did
      succeed, with a column never written, should not be."""
    out = []
    if cfg.group == "task":
        group_of = {e.episode_index: tasks[e.episode_index] for e in episodes}
    elif cfg.group == "suite" and suites:
        group_of = {e.episode_index: suites[e.episode_index] for e in episodes}
    else:
        group_of = {e.episode_index: "all" for e in episodes}
    sizes = Counter(group_of.values())
    alone = sorted(g for g, n in sizes.items() if n == 1)
    if alone:
        shown = ", ".join(repr(g) for g in alone[:5]) + (" ..." if len(alone) > 5 else "")
        out.append(
            f"{len(alone)} of {len(sizes)} advantage groups (--group {cfg.group}) hold one "
            f"episode ({shown}): its advantages only rank its frames by how near they are to "
            "its end; give the task several episodes, or compare across tasks with "
            "--group all (or --group suite)"
        )
    column = inputs.success not in (None, "collection", "all", "file")
    if column and episodes and not any(e.success for e in episodes):
        out.append(
            f"no episode succeeds by the column {inputs.success}: every episode is labelled as "
            "failed; if these are successful demonstrations whose column was never set, "
            "use --success all (or --success_file FILE)"
        )
    return out


def timing(started: float, n_frames: int) -> dict[str, float]:
    """The run's wall time since ``started`` (``time.perf_counter``) and its frames per second."""
    elapsed = time.perf_counter() - started
    return {"seconds": elapsed, "frames_per_s": n_frames / elapsed}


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
    episodes: Sequence[EpisodeLabels], scores: EpisodeScores, collection: Collection | None
) -> dict:
    """The same ranking of the environment's own return of each episode, when the collector
    recorded it, for comparison with ours; {} otherwise."""
    env = {e: r.env_return for e, r in collection.episodes.items()} if collection else {}
    if not all(env.get(e.episode_index) is not None for e in episodes):
        return {}
    own = {e.episode_index: env[e.episode_index] for e in episodes}
    return {
        "ranking_env_return": ranking(
            own, scores.tasks, scores.ranks, scores.success, scores.lengths
        )
    }
