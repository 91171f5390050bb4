"""One LeRobotDataset v3.0 from selected episodes of several: the data of a continual-learning
stage such as ``L15+G15`` (the first 15 episodes of every task of the ``long`` dataset and of the
``goal`` dataset), trained on like any other dataset.

The episodes are read (:func:`arfm.data.episodes.read_episode`) and written again through
LeRobot's own writer, source after source and in episode order, so the result is an ordinary
dataset with its own contiguous indices and task table. What arfm keeps beside a dataset comes
along, re-indexed:

- the collector's record (``meta/arfm_collection.json``: corruption profile, success, suite per
  episode), when every source has one, so that the ``fm_oracle`` selection works on the result;
- the labels (``arfm_labels.parquet``), when every source has valid labels of one reward
  configuration: the rows of the kept episodes, copied, with their ``index``, ``episode_index``
  and ``task_index`` rewritten. Labels are not recomputed: each suite's labelling (its per-task
  advantage standardisation included) is shared by every stage that uses it.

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
import pyarrow as pa

from arfm.data.chunks import Selection, select_episodes
from arfm.data.episodes import (
    COLLECTION_FILE,
    DatasetError,
    open_dataset,
    read_columns,
    read_episode,
)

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
    labels = _source_labels(sources) if with_labels else None
    collections = [_collection(s.root) for s in sources]

    tmp = out.parent / f".{out.name}.incomplete-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        plan = _write_frames(sources, metas, kept, tmp, progress)
        merged = open_dataset(tmp)
        if all(c is not None for c in collections):
            _write_collection(tmp, merged, sources, collections, plan)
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
            _write_labels(tmp, merged, labels, plan)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _collection(root: str) -> dict | None:
    path = Path(root) / COLLECTION_FILE
    return json.loads(path.read_text()) if path.is_file() else None


def _source_labels(sources: Sequence[Source]) -> list[tuple[pa.Table, dict]]:
    """Every source's validated label table and metadata; one reward configuration for all."""
    from arfm.data.labels import read_labels, validate_labels

    found = []
    for s in sources:
        table, metadata = read_labels(s.root)
        try:
            validate_labels(s.root, table, metadata)
        except ValueError as err:
            raise ValueError(f"cannot carry the labels of {s.root} over: {err}") from None
        found.append((table, metadata))
    configs = {json.dumps(m.get("config"), sort_keys=True) for _, m in found}
    if len(configs) > 1:
        raise ValueError(
            "the sources' labels were made with different labelling configurations; label "
            "every source with the same `arfm label` options first"
        )
    return found


@dataclass(frozen=True)
class _Placed:
    source: int
    old_episode: int
    new_episode: int
    old_from: int
    new_from: int
    length: int
    task: str


def _write_frames(sources, metas, kept, tmp: Path, progress: bool) -> list[_Placed]:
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
    placed: list[_Placed] = []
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
                    _Placed(i, e, len(placed), ep.from_index, new_from, ep.length, ep.tasks[0])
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


def _write_collection(
    tmp: Path, merged, sources, collections: list[dict], plan: list[_Placed]
) -> None:
    task_of = {text: i for i, text in merged.tasks.items()}
    by_source = [{int(e["episode_index"]): e for e in c.get("episodes", ())} for c in collections]
    episodes = []
    for p in plan:
        record = dict(by_source[p.source].get(p.old_episode, {}))
        record.setdefault("suite", collections[p.source].get("suite"))
        record.update(
            episode_index=p.new_episode,
            task_index=task_of[p.task],
            source=str(sources[p.source].root),
            source_episode_index=p.old_episode,
        )
        episodes.append(record)
    tasks = {}
    for c in collections:
        for t in c.get("tasks", ()):
            if t.get("instruction") in task_of:
                tasks[task_of[t["instruction"]]] = {**t, "task_index": task_of[t["instruction"]]}
    first = collections[0]
    record = {
        "format_version": first.get("format_version"),
        "suite": "+".join(str(c.get("suite")) for c in collections),
        "merged_from": [str(s.root) for s in sources],
        "tasks": [tasks[i] for i in sorted(tasks)],
        "corruption_profiles": first.get("corruption_profiles", first.get("profiles")),
        "fps": first.get("fps"),
        "image_size": first.get("image_size"),
        "total_episodes": len(episodes),
        "total_frames": sum(p.length for p in plan),
        "episodes": episodes,
    }
    (tmp / COLLECTION_FILE).write_text(json.dumps(record, indent=2) + "\n")


def _write_labels(
    tmp: Path, merged, labels: list[tuple[pa.Table, dict]], plan: list[_Placed]
) -> None:
    from arfm.data.labels import dataset_fingerprint, write_labels

    task_of = {text: i for i, text in merged.tasks.items()}
    parts = []
    for p in plan:
        table, _ = labels[p.source]
        index = table.column("index").to_numpy()
        rows = np.flatnonzero((index >= p.old_from) & (index < p.old_from + p.length))
        part = table.take(pa.array(rows)).sort_by("index")
        n = part.num_rows
        if n != p.length:
            raise ValueError(f"labels of episode {p.old_episode} hold {n} of its {p.length} frames")
        replace = {
            "index": np.arange(p.new_from, p.new_from + n, dtype=np.int64),
            "episode_index": np.full(n, p.new_episode, dtype=np.int64),
            "task_index": np.full(n, task_of[p.task], dtype=np.int64),
        }
        for name, values in replace.items():
            if name in part.column_names:
                i = part.column_names.index(name)
                part = part.set_column(i, name, pa.array(values, type=part.schema.field(i).type))
        parts.append(part.replace_schema_metadata(None))
    metadata = dict(labels[0][1])
    metadata.update(
        fingerprint=dataset_fingerprint(merged),
        n_frames=sum(p.length for p in plan),
        merged_from=[m.get("fingerprint") for _, m in labels],
    )
    write_labels(tmp, pa.concat_tables(parts), metadata)
