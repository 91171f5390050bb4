"""What arfm keeps beside a dataset, carried over to a dataset made from its episodes.

A derived dataset (a continual stage merged from several sources, :mod:`arfm.data.merge`; a
dataset whose episodes are repeated by their advantage, :mod:`arfm.data.resample`) places each
episode it takes at a new episode index and frame range. Two side files follow the episodes:

- the collector's record (``meta/arfm_collection.json``: corruption profile, success, suite per
  episode), so that the ``fm_oracle`` selection works on the result;
- the labels (``arfm_labels.parquet``): the rows of the placed episodes, copied, with ``index``,
  ``episode_index`` and ``task_index`` rewritten and the fingerprint of the new dataset. Labels
  are not recomputed: the source's labelling (its per-task advantage standardisation included)
  is what the derived dataset trains on.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from arfm.data.episodes import COLLECTION_FILE


@dataclass(frozen=True)
class Placed:
    """One episode of a source at its place in the derived dataset."""

    source: int
    """Which source (position in the list of sources)."""
    old_episode: int
    new_episode: int
    old_from: int
    """Global frame index of its first frame in the source."""
    new_from: int
    length: int
    task: str


def read_collection(root: str | Path) -> dict | None:
    """A dataset's collector record as stored, or None when it has none."""
    path = Path(root) / COLLECTION_FILE
    return json.loads(path.read_text()) if path.is_file() else None


SOURCE_INPUTS = ("camera_main", "camera_wrist", "joints", "success", "success_file")
"""LabelConfig fields that name a source's own inputs (its keys, where its outcomes come from),
which may differ between the datasets of one merge."""


def source_labels(roots: Sequence[str | Path]) -> list[tuple[pa.Table, dict]]:
    """Every source's validated label table and metadata; one reward configuration for all: the
    settings that decide the labels (arfm.rewards.config.label_settings), each source's own
    inputs (SOURCE_INPUTS) aside, must be equal, so that the merged advantages are of one kind."""
    from arfm.data.labels import read_labels, validate_labels

    found = []
    for root in roots:
        table, metadata = read_labels(root)
        try:
            validate_labels(root, table, metadata)
        except ValueError as err:
            raise type(err)(f"cannot carry the labels of {root} over: {err}") from None
        found.append((table, metadata))
    from arfm.config import differences

    settings = [reward_settings(m.get("config")) for _, m in found]
    for root, other in zip(roots[1:], settings[1:], strict=True):
        if fields := differences(settings[0], other):
            raise ValueError(
                f"the labels of {roots[0]} and {root} were made with other labelling settings "
                f"({', '.join(fields)}); label every source with the same `arfm label` "
                "settings first"
            )
    return found


def reward_settings(config: dict | None) -> dict:
    """What of a label record's configuration must agree between the sources of a merge."""
    from arfm.rewards.config import label_settings

    if config is None:  # labels not made by `arfm label` (e.g. synthetic tables)
        return {}
    return {k: v for k, v in label_settings(config).items() if k not in SOURCE_INPUTS}


def write_collection(
    out: Path,
    derived,
    roots: Sequence[str | Path],
    collections: Sequence[dict],
    plan: Sequence[Placed],
    origin: Mapping,
) -> None:
    """``out``'s collector record: each placed episode's source record at its new index (with
    ``source`` and ``source_episode_index``), the tasks ``derived`` (its DatasetMeta) holds, and
    ``origin`` (where the dataset came from) merged into the top level."""
    task_of = {text: i for i, text in derived.tasks.items()}
    by_source = [{int(e["episode_index"]): e for e in c.get("episodes", ())} for c in collections]
    episodes = []
    for p in plan:
        record = dict(by_source[p.source].get(p.old_episode, {}))
        record.setdefault("suite", collections[p.source].get("suite"))
        record.update(
            episode_index=p.new_episode,
            task_index=task_of[p.task],
            source=str(roots[p.source]),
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
        **origin,
        "tasks": [tasks[i] for i in sorted(tasks)],
        "corruption_profiles": first.get("corruption_profiles", first.get("profiles")),
        "fps": first.get("fps"),
        "image_size": first.get("image_size"),
        "total_episodes": len(episodes),
        "total_frames": sum(p.length for p in plan),
        "episodes": episodes,
    }
    (out / COLLECTION_FILE).write_text(json.dumps(record, indent=2) + "\n")


def write_labels(
    out: Path,
    derived,
    labels: Sequence[tuple[pa.Table, dict]],
    plan: Sequence[Placed],
    origin_key: str,
) -> None:
    """``out``'s label table: every placed episode's source rows at its new indices. The
    metadata is the first source's, with the derived dataset's fingerprint and frame count, and
    the sources' fingerprints under ``origin_key``."""
    from arfm.data.labels import dataset_fingerprint
    from arfm.data.labels import write_labels as write_table

    task_of = {text: i for i, text in derived.tasks.items()}
    parts = []
    # per source its rows in index order, so that an episode's rows are one slice of them (a
    # resampled dataset places each source episode many times)
    orders, sorted_index = [], []
    for table, _ in labels:
        index = table.column("index").to_numpy()
        order = np.argsort(index, kind="stable")
        orders.append(order)
        sorted_index.append(index[order])
    for p in plan:
        table, _ = labels[p.source]
        lo, hi = np.searchsorted(sorted_index[p.source], [p.old_from, p.old_from + p.length])
        part = table.take(pa.array(orders[p.source][lo:hi]))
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
        fingerprint=dataset_fingerprint(derived),
        n_frames=sum(p.length for p in plan),
        **{origin_key: [m.get("fingerprint") for _, m in labels]},
    )
    write_table(out, pa.concat_tables(parts), metadata)
