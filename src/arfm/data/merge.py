"""One LeRobotDataset v3.0 from selected episodes of several: the data of a continual-learning
stage such as ``L15+G15`` (the first 15 episodes of every task of the ``long`` dataset and of the
``goal`` dataset), trained on like any other dataset.

The episodes are read (:func:`arfm.data.episodes.read_episode`) and written again through
LeRobot's own writer, source after source and in episode order, so the result is an ordinary
dataset with its own contiguous indices and task table. The collector's record and the labels
come along, re-indexed, when every source has them (:mod:`arfm.data.reindex`).

The result is written to a temporary folder and renamed into place, so an interrupted merge leaves
nothing that looks finished.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from arfm.data import reindex
from arfm.data.chunks import Selection, select_episodes
from arfm.data.episodes import DatasetError, open_dataset, read_columns, read_episode
from arfm.data.reindex import Placed

#: Columns LeRobot writes by itself for every frame.
LEROBOT_KEYS = ("index", "episode_index", "frame_index", "timestamp", "task_index")
MERGE_FILE = "meta/arfm_merge.json"


@dataclass(frozen=True)
class Source:
    """Part of a dataset: the episodes ``selection`` keeps of the dataset at ``root``."""

    root: str
    selection: Selection = field(default_factory=Selection)


def _features(meta) -> dict:
    return {
        k: {"dtype": f["dtype"], "shape": tuple(f["shape"]), "names": f.get("names")}
        for k, f in meta.features.items()
        if k not in LEROBOT_KEYS
    }


def merge_datasets(sources: Sequence[Source], out: str | Path, progress: bool = True) -> Path:
    """Write the episodes ``sources`` select into one new dataset at ``out``; its root.

    Raises ValueError (before anything is written) when the sources disagree on fps or
    features, or a selection cannot be met (e.g. k larger than a task holds), and when ``out``
    exists already.
    """
    from arfm.data.labels import LABELS_FILE

    out = Path(out)
    if out.exists():
        raise ValueError(f"{out} exists already; remove it or choose another destination")
    if not sources:
        raise ValueError("merge_datasets needs at least one source")
    metas = [open_dataset(s.root) for s in sources]
    kept = []
    for src, meta in zip(sources, metas, strict=True):
        cols = read_columns(meta, ["task_index"])
        kept.append(select_episodes(meta, cols["index"], cols["task_index"], src.selection))
    first = metas[0]
    for src, meta in zip(sources[1:], metas[1:], strict=True):
        if meta.fps != first.fps:
            raise ValueError(f"{src.root} runs at {meta.fps} fps, {sources[0].root} at {first.fps}")
        if _features(meta) != _features(first):
            raise ValueError(
                f"{src.root} and {sources[0].root} have different features: only datasets "
                "recorded alike can be merged"
            )
    with_labels = all((Path(s.root) / LABELS_FILE).is_file() for s in sources)
    labels = reindex.source_labels([s.root for s in sources]) if with_labels else None
    collections = [reindex.read_collection(s.root) for s in sources]

    tmp = out.parent / f".{out.name}.incomplete-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        plan = _write_frames(sources, metas, kept, tmp, progress)
        merged = open_dataset(tmp)
        roots = [s.root for s in sources]
        if all(c is not None for c in collections):
            origin = {"merged_from": [str(r) for r in roots]}
            reindex.write_collection(tmp, merged, roots, collections, plan, origin)
        (tmp / MERGE_FILE).write_text(
            json.dumps(
                {
                    "sources": [
                        {
                            "root": str(Path(s.root).resolve()),
                            "tasks": list(s.selection.tasks),
                            "episodes_per_task": s.selection.episodes_per_task,
                            "profiles": list(s.selection.profiles),
                            "episodes": k,
                        }
                        for s, k in zip(sources, kept, strict=True)
                    ]
                },
                indent=2,
            )
            + "\n"
        )
        if labels is not None:
            reindex.write_labels(tmp, merged, labels, plan, "merged_from")
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_frames(sources, metas, kept, tmp: Path, progress: bool) -> list[Placed]:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm.auto import tqdm

    first = metas[0]
    features = _features(first)
    keys = list(features)
    bars = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    dataset = None
    placed: list[Placed] = []
    total = sum(len(k) for k in kept)
    try:
        dataset = LeRobotDataset.create(
            repo_id=f"arfm/{tmp.name.lstrip('.')}",
            fps=round(first.fps),
            features=features,
            root=tmp,
            use_videos=any(f["dtype"] == "video" for f in features.values()),
            video_backend="pyav",
        )
        bar = tqdm(total=total, unit="ep", desc="merge", disable=not progress, leave=False)
        new_from = 0
        for i, (meta, episodes) in enumerate(zip(metas, kept, strict=True)):
            for e in episodes:
                ep = meta.episode(e)
                if len(ep.tasks) != 1:
                    raise DatasetError(f"{meta.root}: episode {e} has {len(ep.tasks)} tasks, not 1")
                arrays = read_episode(meta, e, keys)
                for t in range(ep.length):
                    frame = {k: arrays[k][t] for k in keys}
                    for k in keys:  # LeRobot wants shape (1,) features as arrays, not scalars
                        if np.ndim(frame[k]) == 0:
                            frame[k] = np.asarray([frame[k]])
                    frame["task"] = ep.tasks[0]
                    dataset.add_frame(frame)
                dataset.save_episode(parallel_encoding=False)
                placed.append(
                    Placed(i, e, len(placed), ep.from_index, new_from, ep.length, ep.tasks[0])
                )
                new_from += ep.length
                bar.update()
        bar.close()
        dataset.finalize()
        images = tmp / "images"
        if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
            shutil.rmtree(images)
    except BaseException:
        if dataset is not None:
            with contextlib.suppress(Exception):
                dataset.finalize()
        raise
    finally:
        if bars:
            datasets.enable_progress_bars()
    return placed
