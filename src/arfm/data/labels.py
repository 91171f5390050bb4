"""The label side table ``arfm_labels.parquet`` in a dataset's root (docs/algorithm.md).

LeRobot's preprocessors drop batch columns they do not know, so per-frame labels live beside the
dataset, keyed by its global frame ``index``, and a training loop looks them up per batch::

    labels = LabelTable.load(dataset_root)              # checks the labels match the dataset
    adv = labels.advantages(batch["index"])             # [B] float32, on batch["index"]'s device

The table holds one row per frame (``index``, ``episode_index``, ``frame_index``, ``task_index``,
``segment``, one column per reward component used, ``reward``, ``rtg``, ``advantage``). Its parquet
schema metadata (key ``arfm``) records the labelling config and a fingerprint of the dataset, so
labels of a dataset that changed since (re-collected, episodes appended) are refused as stale.
Files are written to a temporary name and renamed, so a labelling run that fails leaves no
partial table behind.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from arfm.data.episodes import DatasetMeta, open_dataset, read_columns
from arfm.io import atomic_write, read_json_object

if TYPE_CHECKING:  # torch is imported where tensors are made: the file names here need none
    import torch

LABELS_FILE = "arfm_labels.parquet"
SUMMARY_FILE = "arfm_labels.json"
FORMAT_VERSION = 1
_METADATA_KEY = b"arfm"


class StaleLabelsError(ValueError):
    """Labels that do not belong to the dataset as it is now."""


FINGERPRINT_VERSION = "v2"
"""v2: the bytes of every data file; v1 (before): file sizes only, which missed a same-size rewrite."""
VIDEO_SAMPLE = 1 << 20
"""Bytes hashed at each end of a video file (its size too): a re-encoded video changes them."""


def dataset_fingerprint(dataset: DatasetMeta | str | Path) -> str:
    """``v2:`` + SHA-256 (hex) of what a dataset's frames are: info, tasks, the episode table and
    the *content* of its data files.

    Every data parquet file is hashed in full (states, actions, rewards, embedded images: what
    the labels are computed from), a video file by its size and its first and last MiB (hashing
    gigabytes of video on every training start would cost more than it protects), and each
    episode's place in its videos (file and start time) with the episode table. Stable under
    copying the dataset elsewhere; any re-collection, appended episode or rewritten data file —
    even one of the same size — changes it. Computed once per process for files whose sizes and
    modification times have not changed.
    """
    meta = dataset if isinstance(dataset, DatasetMeta) else open_dataset(dataset)
    data_files = sorted({ep.data_file for ep in meta.episodes})
    video_files = sorted({f for ep in meta.episodes for f in ep.video_files.values()})
    stats = tuple(
        (f, st.st_size, st.st_mtime_ns)
        for f in ("meta/info.json", *data_files, *video_files)
        for st in [(meta.root / f).stat()]
    )
    episodes = tuple(
        (ep.episode_index, ep.length, ep.from_index, ep.to_index, ep.data_file, tuple(ep.tasks))
        # Where each video's frames start: shifting it changes every frame an episode reads.
        + (
            (tuple(sorted(ep.video_files.items())), tuple(sorted(ep.video_from_s.items())))
            if ep.video_files
            else ()
        )
        for ep in meta.episodes
    )
    tasks = tuple(sorted(meta.tasks.items()))
    return _fingerprint(str(meta.root.resolve()), stats, episodes, tasks, len(data_files))


@functools.lru_cache(maxsize=32)
def _fingerprint(root: str, stats: tuple, episodes: tuple, tasks: tuple, n_data: int) -> str:
    base = Path(root)
    digest = hashlib.sha256()
    info = read_json_object(base / "meta" / "info.json")
    head = {"info": info, "tasks": tasks, "episodes": episodes}
    digest.update(json.dumps(head, sort_keys=True, separators=(",", ":")).encode())
    for i, (name, size, _) in enumerate(stats[1:]):
        digest.update(f"\0{name}\0{size}\0".encode())
        with open(base / name, "rb") as f:
            if i < n_data:  # a data file: every byte
                while chunk := f.read(1 << 22):
                    digest.update(chunk)
            else:  # a video: both ends
                digest.update(f.read(VIDEO_SAMPLE))
                f.seek(max(0, size - VIDEO_SAMPLE))
                digest.update(f.read(VIDEO_SAMPLE))
    return f"{FINGERPRINT_VERSION}:{digest.hexdigest()}"


def write_labels(root: str | Path, table: pa.Table, metadata: Mapping) -> Path:
    """Write ``table`` (must hold ``index``) with ``metadata`` to ``root/arfm_labels.parquet``."""
    if "index" not in table.column_names:
        raise ValueError("the label table needs an 'index' column")
    meta = dict(metadata)
    meta.setdefault("format_version", FORMAT_VERSION)
    schema_md = dict(table.schema.metadata or {})
    schema_md[_METADATA_KEY] = json.dumps(meta, sort_keys=True).encode()
    table = table.replace_schema_metadata(schema_md)
    path = Path(root) / LABELS_FILE
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))
    return path


def write_summary(root: str | Path, summary: Mapping) -> Path:
    """Write the labelling summary (JSON) to ``root/arfm_labels.json``, atomically."""
    path = Path(root) / SUMMARY_FILE
    text = json.dumps(summary, indent=2, sort_keys=False, allow_nan=False) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text))
    return path


def read_labels(root: str | Path) -> tuple[pa.Table, dict]:
    """The label table of the dataset at ``root`` and its metadata (config, fingerprint)."""
    path = Path(root) / LABELS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: run `arfm label --dataset {root}` first")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise StaleLabelsError(
            f"{path} cannot be read ({err}): the file is damaged; run `arfm label --dataset "
            f"{root}` again"
        ) from None
    raw = (table.schema.metadata or {}).get(_METADATA_KEY)
    if raw is None:
        raise StaleLabelsError(f"{path} carries no arfm metadata; it was not written by arfm label")
    return table, json.loads(raw)


def validate_labels(root: str | Path, table: pa.Table, metadata: Mapping) -> None:
    """Raise :class:`StaleLabelsError` unless the labels match the dataset at ``root``.

    Checks the fingerprint, the frame count, that the table's indices are exactly the
    dataset's global frame indices, and that every float column is finite (in float32, as it is trained).
    """
    meta = open_dataset(root)
    hint = f"re-run `arfm label --dataset {root}`"
    recorded = str(metadata.get("fingerprint", ""))
    if not recorded.startswith(f"{FINGERPRINT_VERSION}:"):
        raise StaleLabelsError(
            f"labels in {root} were written by an older arfm, whose fingerprint of the data "
            f"cannot tell a rewritten data file from the one labelled; {hint}"
        )
    if recorded != dataset_fingerprint(meta):
        raise StaleLabelsError(
            f"labels in {root} were made for another version of the data; {hint}"
        )
    if table.num_rows != meta.total_frames:
        raise StaleLabelsError(
            f"labels in {root} have {table.num_rows} rows, the dataset {meta.total_frames} frames; "
            f"{hint}"
        )
    labelled = np.sort(table.column("index").to_numpy())
    present = read_columns(meta, ["index"])["index"]
    if not np.array_equal(labelled, present):
        raise StaleLabelsError(
            f"labels in {root} cover other frame indices than the dataset; {hint}"
        )
    for name in table.column_names:
        values = table.column(name).to_numpy()
        if not np.issubdtype(values.dtype, np.floating):
            continue
        # Training reads them as float32: 1e300 is finite here and inf there.
        with np.errstate(over="ignore"):
            bad = np.flatnonzero(~np.isfinite(values.astype(np.float32)))
        if len(bad):
            first = int(bad[0])
            frame = int(table.column("index")[first].as_py())
            episode = next(
                (e.episode_index for e in meta.episodes if e.from_index <= frame < e.to_index), "?"
            )
            where = f"episode {episode}, frame index {frame}"
            raise StaleLabelsError(
                f"labels in {root}: column {name} is {values[first]} at {len(bad)} frame(s), the "
                f"first in {where}; check that episode's data, then {hint}"
            )


class LabelTable:
    """Per-frame labels looked up by global frame ``index`` (what ``batch["index"]`` holds)."""

    def __init__(self, index: np.ndarray, columns: Mapping[str, np.ndarray], metadata: Mapping):
        order = np.argsort(index, kind="stable")
        self.index = np.asarray(index, dtype=np.int64)[order]
        if len(self.index) > 1 and not bool(np.all(np.diff(self.index) > 0)):
            raise ValueError("label table: frame indices must be unique")
        self.columns = {k: np.asarray(v)[order] for k, v in columns.items()}
        self.metadata = dict(metadata)
        self._device_cache: dict[tuple[str, str], tuple[torch.Tensor, torch.Tensor]] = {}

    @classmethod
    def load(cls, root: str | Path, validate: bool = True) -> LabelTable:
        """Load ``root/arfm_labels.parquet``; with ``validate``, refuse labels of stale data."""
        table, metadata = read_labels(root)
        if validate:
            validate_labels(root, table, metadata)
        return cls.from_table(table, metadata)

    @classmethod
    def from_table(cls, table: pa.Table, metadata: Mapping) -> LabelTable:
        """The lookup of a label table already read (:func:`read_labels`)."""
        cols = {k: table.column(k).to_numpy() for k in table.column_names if k != "index"}
        return cls(table.column("index").to_numpy(), cols, metadata)

    def __len__(self) -> int:
        return len(self.index)

    def _on(self, device: torch.device, column: str) -> tuple[torch.Tensor, torch.Tensor]:
        import torch

        key = (str(device), column)
        if key not in self._device_cache:
            if column not in self.columns:
                raise KeyError(f"no label column {column!r}; have {sorted(self.columns)}")
            keys = torch.from_numpy(self.index).to(device)
            values = torch.from_numpy(self.columns[column].astype(np.float32)).to(device)
            self._device_cache[key] = (keys, values)
        return self._device_cache[key]

    def lookup(self, index, column: str = "advantage") -> torch.Tensor:
        """``column`` at the global frame indices ``index`` (any shape): float32, same shape.

        Computed on ``index``'s device. Raises ``KeyError`` for an index the table lacks (this
        check reads one flag back from the device).
        """
        import torch

        idx = torch.as_tensor(index)
        if idx.is_floating_point() or idx.dtype == torch.bool:
            raise TypeError(f"frame indices must be integers, got {idx.dtype}")
        keys, values = self._on(idx.device, column)
        flat = idx.reshape(-1).to(torch.int64)
        pos = torch.searchsorted(keys, flat).clamp_max(max(len(keys) - 1, 0))
        if len(keys) == 0 or not bool((keys[pos] == flat).all()):
            missing = flat[keys[pos] != flat][:5].tolist() if len(keys) else flat[:5].tolist()
            raise KeyError(f"frame indices not in the label table, e.g. {missing}")
        return values[pos].reshape(idx.shape)

    def advantages(self, index) -> torch.Tensor:
        """The advantage R* of each frame in ``index``: float32, shape and device of ``index``."""
        return self.lookup(index, "advantage")
