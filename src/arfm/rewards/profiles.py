"""What ``arfm collect`` records about each episode, and how returns rank its corruption profiles.

``meta/arfm_collection.json`` (written by the collector) lists per episode its task, corruption
profile and success, and the profiles with their ``quality_rank`` (0 = clean expert, higher =
worse). The labeller reads success and suites from it; :func:`ranking` measures how well per-episode
scores (the episode mean of the standardised advantage, or any return) rank the episodes of each
task: by profile quality (Spearman, negative = right), by outcome (AUC) and, among successful
episodes, by length (Spearman, negative = right) (docs/rewards.md).

The reader follows :func:`arfm.envs.collect.collection_metadata` (``corruption_profiles`` with
``index``, ``name``, ``quality_rank``; per episode ``profile_index``, ``profile`` (the name),
``success``, ``return`` (the environment's own reward sum); ``suite`` once for the collection)
and also accepts ``profiles`` (a list or a name -> record map), an integer ``profile``,
``profile_name`` and a per-episode ``suite``; other keys are ignored.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from arfm.data.episodes import COLLECTION_FILE
from arfm.io import read_json_object


@dataclass(frozen=True)
class EpisodeRecord:
    """The collector's record of one episode; None = not recorded."""

    episode_index: int
    success: bool | None = None
    profile_index: int | None = None
    profile_name: str | None = None
    quality_rank: int | None = None
    suite: str | None = None
    env_return: float | None = None
    """The environment's own return of the episode (Meta-World's shaped reward), if recorded."""


def _profiles(raw) -> list[dict]:
    if isinstance(raw, Mapping):
        return [
            {"name": name, **(rec if isinstance(rec, Mapping) else {})} for name, rec in raw.items()
        ]
    return [dict(p) for p in raw or () if isinstance(p, Mapping)]


@dataclass(frozen=True, eq=False)
class Collection:
    """The contents of ``meta/arfm_collection.json`` that labelling uses."""

    episodes: Mapping[int, EpisodeRecord]
    """episode_index -> record."""
    profile_ranks: Mapping[int, int]
    """profile index (the ``corruption_profile`` column) -> quality rank."""
    profile_names: Mapping[int, str]
    """profile index -> name."""


def load_collection(root: str | Path) -> Collection | None:
    """The collector's records of the dataset at ``root``; None when it has no collection file."""
    path = Path(root) / COLLECTION_FILE
    if not path.is_file():
        return None
    data = read_json_object(path)
    profiles = _profiles(data.get("corruption_profiles", data.get("profiles")))
    by_index = {int(p.get("index", i)): p for i, p in enumerate(profiles)}
    by_name = {str(p["name"]): p for p in profiles if "name" in p}
    default_suite = data.get("suite")
    records: dict[int, EpisodeRecord] = {}
    for ep in data.get("episodes", ()):
        raw_profile = ep.get("profile")
        index = ep.get("profile_index", raw_profile if isinstance(raw_profile, int) else None)
        name = ep.get("profile_name", raw_profile if isinstance(raw_profile, str) else None)
        profile = by_index.get(index) if index is not None else by_name.get(name)
        if profile is not None:
            name = name if name is not None else profile.get("name")
            if index is None:
                index = next(i for i, p in by_index.items() if p is profile)
        rank = ep.get("quality_rank", profile.get("quality_rank") if profile else None)
        success = ep.get("success")
        suite = ep.get("suite", default_suite)
        env_return = ep.get("return")
        records[int(ep["episode_index"])] = EpisodeRecord(
            episode_index=int(ep["episode_index"]),
            success=None if success is None else bool(success),
            profile_index=None if index is None else int(index),
            profile_name=None if name is None else str(name),
            quality_rank=None if rank is None else int(rank),
            suite=None if suite is None else str(suite),
            env_return=None if env_return is None else float(env_return),
        )
    return Collection(
        episodes=records,
        profile_ranks={
            i: int(p["quality_rank"]) for i, p in by_index.items() if "quality_rank" in p
        },
        profile_names={i: str(p["name"]) for i, p in by_index.items() if "name" in p},
    )


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _spearman(x: np.ndarray, y: np.ndarray) -> tuple[float | None, float | None]:
    """(rho, p) of x against y; (None, None) without a comparison to make."""
    if len(x) < 3 or np.ptp(y) == 0 or np.ptp(x) == 0:
        return None, None
    res = spearmanr(x, y)
    return _finite_or_none(res.statistic), _finite_or_none(res.pvalue)


def auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(a positive's score > a negative's), ties counting 1/2 (Mann-Whitney's AUC)."""
    diff = np.asarray(positive, dtype=np.float64)[:, None] - np.asarray(negative)[None, :]
    return float(np.mean((diff > 0) + 0.5 * (diff == 0)))


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


METRICS = ("rho_rank", "auc_success", "rho_length_success")


def ranking(
    scores: Mapping[int, float],
    tasks: Mapping[int, str],
    ranks: Mapping[int, int] | None = None,
    success: Mapping[int, bool | None] | None = None,
    lengths: Mapping[int, int] | None = None,
) -> dict:
    """How per-episode scores rank the episodes of each task, and the means over tasks.

    ``scores``, ``tasks``: episode_index -> score (e.g. the mean standardised advantage), task;
    ``ranks``: -> profile quality rank (0 = best; missing = no profile), ``success``: -> outcome,
    ``lengths``: -> frames. Per task:

    - ``rho_rank``: Spearman rho(score, quality rank) over the ranked episodes; < 0 is right
      (worse profiles score lower); None with fewer than 3 ranked episodes or one profile.
    - ``auc_success``: P(a successful episode scores above a failed one); None unless both occur.
    - ``rho_length_success``: Spearman rho(score, length) over the successful episodes; < 0 is
      right (shorter scores higher); None with fewer than 3 or a single length.

    Also per task the mean score per rank and, to show which profile the scores misjudge, the
    mean rho_rank over tasks with each rank left out.
    """
    ranks, success, lengths = ranks or {}, success or {}, lengths or {}
    per_task = {}
    without: dict[int, list[float]] = defaultdict(list)
    for task in sorted(set(tasks[e] for e in scores)):
        eps = [e for e in scores if tasks[e] == task]
        entry: dict = {"n_episodes": len(eps)}
        ranked = [e for e in eps if ranks.get(e) is not None]
        g = np.array([scores[e] for e in ranked], dtype=np.float64)
        r = np.array([ranks[e] for e in ranked], dtype=np.int64)
        entry["rho_rank"], entry["p_rank"] = _spearman(g, r)
        entry["n_profiles"] = len(set(r.tolist()))
        entry["mean_score_by_rank"] = {
            str(k): float(g[r == k].mean()) for k in sorted(set(r.tolist()))
        }
        for k in set(r.tolist()):
            rho_k, _ = _spearman(g[r != k], r[r != k])
            if rho_k is not None:
                without[k].append(rho_k)
        won = [scores[e] for e in eps if success.get(e) is True]
        lost = [scores[e] for e in eps if success.get(e) is False]
        entry["n_success"], entry["n_failed"] = len(won), len(lost)
        entry["auc_success"] = auc(np.array(won), np.array(lost)) if won and lost else None
        timed = [e for e in eps if success.get(e) is True and e in lengths]
        entry["rho_length_success"], _ = _spearman(
            np.array([scores[e] for e in timed]), np.array([lengths[e] for e in timed])
        )
        per_task[task] = entry
    return {
        "per_task": per_task,
        "mean": {m: _mean(t[m] for t in per_task.values()) for m in METRICS},
        "n_tasks": {m: sum(t[m] is not None for t in per_task.values()) for m in METRICS},
        "n_tasks_rho_rank_negative": sum(
            t["rho_rank"] is not None and t["rho_rank"] < 0 for t in per_task.values()
        ),
        "mean_rho_rank_without_rank": {
            str(k): float(np.mean(v)) for k, v in sorted(without.items())
        },
    }


def ranking_figures(entry: dict) -> str:
    """One line of a ranking entry (a task's or the mean): rho_rank / AUC_success /
    rho(length | success), n/a where not defined."""

    def shown(key: str, signed: bool) -> str:
        v = entry.get(key)
        return "n/a" if v is None else (f"{v:+.2f}" if signed else f"{v:.2f}")

    return (
        f"rho_rank {shown('rho_rank', True)}, AUC_success {shown('auc_success', False)}, "
        f"rho(length|success) {shown('rho_length_success', True)}"
    )
