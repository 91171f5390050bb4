"""A LeRobotDataset v3.0 read from its root, one whole episode at a time, columns in bulk.

LeRobot's ``__getitem__`` returns one frame per call and decodes its images one by one; labelling
needs every frame of an episode at once, so this module reads the parquet row groups that hold an
episode in one call and decodes its PNG images in one pass (video frames through LeRobot's own
decoder, imported only when a video key is read). It relies on the v3.0 on-disk format alone:

    meta/info.json              fps, features, total_frames, data_path, video_path
    meta/episodes/*/*.parquet   per episode: length, global index range, data and video files
    meta/tasks.parquet          task string (the index) -> task_index
    data/*/*.parquet            the frames, each episode contiguous (LeRobot writes one row group
                                per episode, so the row-group statistics of ``index`` find it)

Shapes (T = frames of one episode): images come back as uint8 [T, H, W, 3] (RGB); features of
shape [D] as [T, D]; features of shape [1] stored as scalars as [T]; other shapes as [T, *shape].
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

CODEBASE_VERSION = "v3.0"
# LeRobotDataset's default: how far a decoded video frame may sit from its requested timestamp.
VIDEO_TOLERANCE_S = 1e-4


COLLECTION_FILE = "meta/arfm_collection.json"
"""What `arfm collect` records about a dataset it made (profiles, seeds, outcomes), in its root."""


class DatasetError(ValueError):
    """A dataset that cannot be read as asked: the message names the episode and the key."""


@dataclass(frozen=True, eq=False)
class EpisodeMeta:
    """Where one episode lives on disk."""

    episode_index: int
    length: int
    from_index: int
    """Global frame ``index`` of the episode's first frame."""
    to_index: int
    """One past the global frame ``index`` of its last frame."""
    data_file: str
    """Parquet file holding its frames, relative to the dataset root."""
    tasks: tuple[str, ...]
    video_files: Mapping[str, str]
    """Video key -> file holding its frames, relative to the root."""
    video_from_s: Mapping[str, float]
    """Video key -> timestamp of its first frame inside that file."""


@dataclass(frozen=True, eq=False)
class DatasetMeta:
    """The metadata of a LeRobotDataset v3.0 on disk."""

    root: Path
    fps: float
    features: Mapping[str, Mapping]
    """Feature key -> LeRobot feature spec (``dtype``, ``shape``, ``names``)."""
    total_frames: int
    episodes: tuple[EpisodeMeta, ...]
    """In ascending order of their global frame index."""
    tasks: Mapping[int, str]
    """task_index -> task string (the instruction)."""

    @property
    def image_keys(self) -> tuple[str, ...]:
        return tuple(k for k, f in self.features.items() if f["dtype"] == "image")

    @property
    def video_keys(self) -> tuple[str, ...]:
        return tuple(k for k, f in self.features.items() if f["dtype"] == "video")

    @property
    def camera_keys(self) -> tuple[str, ...]:
        return self.image_keys + self.video_keys

    def episode(self, episode_index: int) -> EpisodeMeta:
        for ep in self.episodes:
            if ep.episode_index == episode_index:
                return ep
        raise DatasetError(f"episode {episode_index} is not in the dataset at {self.root}")


def open_dataset(root: str | Path) -> DatasetMeta:
    """Read the metadata of the LeRobotDataset v3.0 whose root is ``root`` (offline, no hub)."""
    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobotDataset root: {info_path} is missing")
    try:
        info = json.loads(info_path.read_text())
        info["features"], info["data_path"], info["fps"], info["total_frames"]
    except (ValueError, KeyError, TypeError) as err:
        raise DatasetError(f"{info_path} is not a valid LeRobot info file ({err!r})") from None
    version = info.get("codebase_version")
    if version != CODEBASE_VERSION:
        raise DatasetError(
            f"{root}: codebase_version {version!r}, arfm reads LeRobotDataset {CODEBASE_VERSION}"
        )
    features = info["features"]
    video_keys = [k for k, f in features.items() if f["dtype"] == "video"]

    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise DatasetError(f"{root}: no episode metadata under meta/episodes")
    wanted = [
        "episode_index",
        "length",
        "dataset_from_index",
        "dataset_to_index",
        "data/chunk_index",
        "data/file_index",
        "tasks",
    ]
    for key in video_keys:
        wanted += [f"videos/{key}/chunk_index", f"videos/{key}/file_index"]
        wanted += [f"videos/{key}/from_timestamp"]
    tables = []
    for path in episode_files:
        try:
            tables.append(pq.read_table(path, columns=wanted))
        except (pa.ArrowException, OSError) as err:
            raise DatasetError(f"{path} cannot be read as episode metadata: {err}") from None
    rows = pa.concat_tables(tables).to_pylist()
    episodes = []
    for row in sorted(rows, key=lambda r: r["dataset_from_index"]):
        video_files, video_from_s = {}, {}
        for key in video_keys:
            video_files[key] = info["video_path"].format(
                video_key=key,
                chunk_index=row[f"videos/{key}/chunk_index"],
                file_index=row[f"videos/{key}/file_index"],
            )
            video_from_s[key] = float(row[f"videos/{key}/from_timestamp"])
        episodes.append(
            EpisodeMeta(
                episode_index=int(row["episode_index"]),
                length=int(row["length"]),
                from_index=int(row["dataset_from_index"]),
                to_index=int(row["dataset_to_index"]),
                data_file=info["data_path"].format(
                    chunk_index=row["data/chunk_index"], file_index=row["data/file_index"]
                ),
                tasks=tuple(row["tasks"] or ()),
                video_files=video_files,
                video_from_s=video_from_s,
            )
        )

    _check_episodes(root, info, episodes)
    _check_data_files(root, features, episodes)
    # LeRobot writes the tasks as a pandas frame indexed by the task string (column ``task``).
    tasks_path = root / "meta" / "tasks.parquet"
    try:
        tasks_table = pq.read_table(tasks_path)
    except (pa.ArrowException, OSError) as err:
        raise DatasetError(f"{tasks_path} cannot be read: {err}") from None
    task_column = "task" if "task" in tasks_table.column_names else "__index_level_0__"
    tasks = {
        int(i): str(task)
        for task, i in zip(
            tasks_table.column(task_column).to_pylist(),
            tasks_table.column("task_index").to_pylist(),
            strict=True,
        )
    }
    return DatasetMeta(
        root=root,
        fps=float(info["fps"]),
        features=features,
        total_frames=int(info["total_frames"]),
        episodes=tuple(episodes),
        tasks=tasks,
    )


def _check_episodes(root: Path, info: dict, episodes: list[EpisodeMeta]) -> None:
    """The episode table agrees with info.json and the files it names exist."""
    total = sum(e.length for e in episodes)
    if int(info["total_frames"]) != total:
        raise DatasetError(
            f"{root}: meta/info.json says total_frames {info['total_frames']}, its episodes hold "
            f"{total} frames; the dataset's metadata is inconsistent"
        )
    for e in episodes:
        if e.to_index - e.from_index != e.length:
            raise DatasetError(
                f"{root}: episode {e.episode_index} has length {e.length} but frame indices "
                f"[{e.from_index}, {e.to_index})"
            )
    files: dict[str, list[int]] = {}
    for e in episodes:
        for f in (e.data_file, *e.video_files.values()):
            files.setdefault(f, []).append(e.episode_index)
    for f, eps in files.items():
        if not (root / f).is_file():
            raise DatasetError(
                f"{root}: {f} is missing (it holds episode(s) {eps[0]}"
                f"{f'-{eps[-1]}' if len(eps) > 1 else ''}); the dataset is incomplete"
            )


def _check_data_files(root: Path, features: Mapping, episodes: list[EpisodeMeta]) -> None:
    """Each data file's footer reads, holds every column info.json lists (all features but the
    videos) and as many rows as its episodes: checked from the footers alone, before any work."""
    expected = [k for k, f in features.items() if f.get("dtype") != "video"]
    rows: dict[str, int] = {}
    for e in episodes:
        rows[e.data_file] = rows.get(e.data_file, 0) + e.length
    for f, n in rows.items():
        path = root / f
        with _reading(path, "its Parquet footer"):
            md = pq.read_metadata(path)
        names = set(md.schema.to_arrow_schema().names)
        missing = [k for k in expected if k not in names]
        if missing:
            raise DatasetError(
                f"{path} lacks the column(s) {missing} that meta/info.json lists: the file was "
                "rewritten without them or belongs to another dataset; restore it, or remove "
                "the features from meta/info.json if the dataset no longer has them"
            )
        if md.num_rows != n:
            raise DatasetError(
                f"{path} holds {md.num_rows} frames, meta/episodes says {n}: the file is "
                "incomplete or from another version of the dataset"
            )


class _reading:
    """Reading ``path``: a Parquet or I/O error becomes a :class:`DatasetError` naming the file
    and what was being read (a truncated file, corrupt pages)."""

    def __init__(self, path: Path, what: str):
        self.path, self.what = path, what

    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if isinstance(err, (pa.ArrowException, OSError)):
            raise DatasetError(
                f"{self.path} cannot be read ({self.what}: {err}): the file is cut short or "
                "corrupt; restore it from the dataset's source"
            ) from None
        return False


def _check_keys(meta: DatasetMeta, keys: Sequence[str], where: str) -> None:
    unknown = [k for k in keys if k not in meta.features]
    if unknown:
        raise DatasetError(
            f"{where}: unknown key(s) {unknown}; the dataset has {sorted(meta.features)}"
        )


@lru_cache(maxsize=8)
def _parquet_file(path: str, mtime_ns: int, size: int) -> pq.ParquetFile:
    # Keyed by mtime and size as well: a rewritten file must not be read with a stale footer.
    del mtime_ns, size
    return pq.ParquetFile(path)


def _open_parquet(path: Path) -> pq.ParquetFile:
    stat = path.stat()
    return _parquet_file(str(path), stat.st_mtime_ns, stat.st_size)


def _row_groups_overlapping(pf: pq.ParquetFile, lo: int, hi: int) -> list[int]:
    """Row groups that may hold global indices in [lo, hi) (all of them without statistics)."""
    md = pf.metadata
    # Statistics are per leaf column (an image struct has two leaves), so find ``index`` by path.
    col = next(j for j in range(md.num_columns) if md.schema.column(j).path == "index")
    selected = []
    for i in range(md.num_row_groups):
        stats = md.row_group(i).column(col).statistics
        if stats is None or not stats.has_min_max or (stats.min < hi and stats.max >= lo):
            selected.append(i)
    return selected


def _decode_images(column: pa.ChunkedArray, key: str, episode_index: int) -> np.ndarray:
    """PNG/JPEG bytes of a LeRobot ``image`` column -> uint8 [T, H, W, 3] RGB."""
    blobs = column.combine_chunks().field("bytes").to_pylist()
    frames = []
    for t, blob in enumerate(blobs):
        if blob is None:
            raise DatasetError(
                f"episode {episode_index}, key {key!r}: frame {t} has no image bytes"
            )
        img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR_RGB)
        if img is None:
            raise DatasetError(f"episode {episode_index}, key {key!r}: frame {t} does not decode")
        frames.append(img)
    try:
        return np.stack(frames)
    except ValueError as err:
        raise DatasetError(f"episode {episode_index}, key {key!r}: images differ in size") from err


def _to_numpy(column: pa.ChunkedArray, feature: Mapping, n: int) -> np.ndarray:
    arr = column.combine_chunks()
    if pa.types.is_fixed_size_list(arr.type) or pa.types.is_list(arr.type):
        values = arr.flatten().to_numpy(zero_copy_only=False)
        shape = tuple(int(s) for s in feature["shape"])
        return values.reshape((n, -1) if len(shape) <= 1 else (n, *shape))
    return arr.to_numpy(zero_copy_only=False)


@lru_cache(maxsize=1)
def video_backend() -> str:
    """torchcodec when it loads (it needs the shared libraries of FFmpeg 4 to 8, libavutil.so.56
    to .60), else PyAV (its wheel bundles FFmpeg): decided once per process and quietly, where
    LeRobot's default logs a page of load errors on every decoded episode."""
    import importlib

    try:
        importlib.import_module("torchcodec.decoders")
        return "torchcodec"
    except (ImportError, OSError, RuntimeError):
        return "pyav"


def _decode_video(meta: DatasetMeta, ep: EpisodeMeta, key: str, timestamps: np.ndarray):
    from lerobot.datasets.video_utils import decode_video_frames

    path = meta.root / ep.video_files[key]
    query = (ep.video_from_s[key] + timestamps.astype(np.float64)).tolist()
    try:
        frames = decode_video_frames(
            path, query, VIDEO_TOLERANCE_S, backend=video_backend(), return_uint8=True
        )
    except Exception as err:
        raise DatasetError(f"episode {ep.episode_index}, key {key!r}: {err}") from err
    return frames.permute(0, 2, 3, 1).contiguous().numpy()  # [T, C, H, W] -> [T, H, W, C]


def read_episode(
    meta: DatasetMeta, episode_index: int, keys: Sequence[str]
) -> dict[str, np.ndarray]:
    """The columns ``keys`` of one episode, every frame, plus ``index``: name -> array [T, ...].

    Image and video keys are decoded to uint8 [T, H, W, 3]. Raises :class:`DatasetError` naming
    the episode and key when a key is unknown or the stored frames disagree with the metadata.
    """
    ep = meta.episode(episode_index)
    where = f"episode {episode_index}"
    _check_keys(meta, keys, where)
    videos = [k for k in keys if meta.features[k]["dtype"] == "video"]
    stored = list(dict.fromkeys(["index", *(["timestamp"] if videos else []), *keys]))
    stored = [k for k in stored if k not in videos]

    table = _episode_table(meta, ep, stored, where)
    out: dict[str, np.ndarray] = {}
    for key in stored:
        feature = meta.features[key]
        if feature["dtype"] == "image":
            out[key] = _decode_images(table.column(key), key, episode_index)
        else:
            out[key] = _to_numpy(table.column(key), feature, ep.length)
    for key in videos:
        out[key] = _decode_video(meta, ep, key, out["timestamp"])
    return out


def episode_rows(meta: DatasetMeta, ep: EpisodeMeta) -> pa.Table:
    """Every stored column of one episode's frames (images as stored, no video), in ``index``
    order, with the data file's schema (and its metadata)."""
    return _episode_table(meta, ep, None, f"episode {ep.episode_index}")


def _episode_table(
    meta: DatasetMeta, ep: EpisodeMeta, columns: list[str] | None, where: str
) -> pa.Table:
    """The rows of episode ``ep`` (``columns``, None: all), read from the row groups that hold
    them; DatasetError unless they are exactly its global indices."""
    with _reading(meta.root / ep.data_file, f"{where}, columns {columns or 'all'}"):
        pf = _open_parquet(meta.root / ep.data_file)
        groups = _row_groups_overlapping(pf, ep.from_index, ep.to_index)
        table = pf.read_row_groups(groups, columns=columns)
    index = table.column("index").to_numpy()
    lo, hi = np.searchsorted(index, [ep.from_index, ep.to_index])
    table = table.slice(int(lo), int(hi - lo))
    index = index[lo:hi]
    if len(index) != ep.length or not np.array_equal(index, np.arange(ep.from_index, ep.to_index)):
        raise DatasetError(
            f"{where}, key 'index': {ep.data_file} holds {len(index)} of its frames, "
            f"the metadata says {ep.length} (global indices {ep.from_index}..{ep.to_index - 1})"
        )
    return table


def read_columns(meta: DatasetMeta, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """Non-image columns of the whole dataset, in ascending ``index`` order: name -> [N, ...]."""
    _check_keys(meta, keys, "dataset")
    cameras = [k for k in keys if k in meta.camera_keys]
    if cameras:
        raise DatasetError(f"read_columns reads no image or video keys, got {cameras}")
    stored = list(dict.fromkeys(["index", *keys]))
    files = sorted({ep.data_file for ep in meta.episodes})
    tables = []
    for f in files:
        with _reading(meta.root / f, f"columns {stored}"):
            tables.append(pq.read_table(meta.root / f, columns=stored))
    table = pa.concat_tables(tables).sort_by("index")
    return {k: _to_numpy(table.column(k), meta.features[k], table.num_rows) for k in stored}


def read_frames(meta: DatasetMeta, key: str, index: np.ndarray) -> np.ndarray:
    """Camera ``key`` at the global frame indices ``index`` [B] (any order, repeats allowed):
    uint8 [B, H, W, 3], what ``read_episode`` gives for those frames.

    For training on datasets too large to decode whole: an ``image`` key reads only the row
    groups holding the frames, a ``video`` key decodes the frames' timestamps episode by episode.
    """
    if key not in meta.camera_keys:
        raise DatasetError(f"read_frames reads image or video keys, got {key!r}")
    index = np.asarray(index, dtype=np.int64)
    starts = np.array([ep.from_index for ep in meta.episodes])
    which = np.searchsorted(starts, index, side="right") - 1
    if len(index) and (
        which.min() < 0 or (index >= np.array([meta.episodes[w].to_index for w in which])).any()
    ):
        raise DatasetError(f"frame indices outside the dataset at {meta.root}: {index.tolist()}")
    video = meta.features[key]["dtype"] == "video"
    out: np.ndarray | None = None
    groups: dict = {}
    for pos, w in enumerate(which):
        ep = meta.episodes[w]
        groups.setdefault(ep.episode_index if video else ep.data_file, []).append(pos)
    for group, positions in groups.items():
        wanted = index[positions]
        if video:
            ep = meta.episode(group)
            rows = _rows(meta.root / ep.data_file, ["index", "timestamp"], wanted)
            frames = _decode_video(meta, ep, key, rows["timestamp"])
        else:
            rows = _rows(meta.root / group, ["index", key], wanted)
            frames = _decode_images(
                rows[key], key, int(meta.episodes[which[positions[0]]].episode_index)
            )
        if out is None:
            out = np.empty((len(index), *frames.shape[1:]), dtype=np.uint8)
        out[positions] = frames
    if out is None:
        h, w = (int(s) for s in meta.features[key]["shape"][:2])
        return np.empty((0, h, w, 3), dtype=np.uint8)
    return out


def _rows(path: Path, columns: list[str], wanted: np.ndarray) -> dict:
    """``columns`` of the rows whose ``index`` is each of ``wanted`` [n], in that order. Opens its
    own reader: a cached ``ParquetFile`` must not be read from two threads at once."""
    with _reading(path, f"columns {columns}"):
        pf = pq.ParquetFile(path)
        table = pf.read_row_groups(
            _row_groups_overlapping(pf, int(wanted.min()), int(wanted.max()) + 1), columns=columns
        )
    index = table.column("index").to_numpy()
    order = np.argsort(index, kind="stable")
    at = order[np.searchsorted(index, wanted, sorter=order)]
    if not np.array_equal(index[at], wanted):
        raise DatasetError(f"frames {wanted.tolist()} are not all stored where the metadata says")
    taken = table.take(pa.array(at))
    return {
        c: taken.column(c) if c not in ("index", "timestamp") else taken.column(c).to_numpy()
        for c in columns
    }
