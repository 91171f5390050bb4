"""A dataset whose uniform frames are advantage sampling's draws: ``arfm resample``.

Advantage sampling (``--data.sampling advantage``, the ``*_adv`` methods) draws each frame with
probability p_i ∝ exp(mean R* of its episode / T), every task keeping its share of the frames
(:func:`arfm.train.sampling.advantage_probabilities`). A training loop that draws frames
uniformly, such as ``lerobot-train``'s, has no place for such a sampler; but drawn uniformly from
a dataset in which episode e appears c_e times, a frame of e is drawn with probability
c_e / sum_f c_f L_f (L: episode lengths). So the sampler becomes data: with r_e = N p_i the rate
of e's frames relative to uniform (N frames, sum_e r_e L_e = N) and a scale s, c_e is s r_e
rounded (:func:`episode_copies`); the result holds about s N frames, and its distribution over
the source's frames is within a total-variation distance of p that falls as s grows
(:func:`total_variation`; with ``scale="auto"`` the smallest integer s that meets a tolerance).
Episodes whose s r_e rounds to 0 are left out.

The copies are written without re-encoding anything: each is a new episode whose data rows (the
states, actions and stored images of the source's rows) carry new ``index`` and
``episode_index`` values, and whose row in ``meta/episodes`` points to the source's own video
segment (same file, same start time). Videos are hard-linked from the source where the file
system allows it, else copied. Tasks, normalisation statistics and the other files of ``meta/``
are the source's (the policy normalises as it would on the source). The labels and the
collector's record follow, re-indexed (:mod:`arfm.data.reindex`), so ``arfm train`` and the
``lerobot-train`` plugin read the result as any labelled dataset. ``meta/arfm_resample.json``
records the temperature, the share, the scale, the distance and every source episode's count.

One resampling per destination at a time (a lock beside it, :mod:`arfm.locks`); the result is
written to a temporary folder beside ``out`` and renamed into place, and the temporary folders
of killed runs are removed by the next one.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from arfm.data import reindex
from arfm.data.config import MAX_SCALE, ResampleConfig
from arfm.data.episodes import (
    COLLECTION_FILE,
    DatasetError,
    DatasetMeta,
    episode_rows,
    open_dataset,
    read_columns,
)
from arfm.data.labels import LabelTable
from arfm.data.reindex import Placed
from arfm.io import read_json_object

RESAMPLE_FILE = "meta/arfm_resample.json"
ROWS_PER_DATA_FILE = 1_000_000
"""Frames per written data file at most (LeRobot's own writer splits by size; so does this,
by whichever limit comes first)."""


@dataclass(frozen=True)
class Resampled:
    """What a resampling did (also written to ``meta/arfm_resample.json``)."""

    source: str
    temperature: float
    effective_share: float
    """1 / (N sum p_i^2) of the sampler's distribution over the source's frames."""
    scale: float
    total_variation: float
    """Between the result's uniform draws and the sampler's distribution, over source frames."""
    source_episodes: int
    source_frames: int
    episodes: int
    frames: int
    left_out: int
    """Source episodes with no copy."""
    copies: dict[int, int]
    """Source episode index -> its number of copies."""
    videos_copied: int
    """Video files copied because they could not be hard-linked."""


def episode_copies(rates: np.ndarray, scale: float) -> np.ndarray:
    """c_e = round(scale r_e) for the rates r [E] of the episodes' frames relative to uniform
    (ties to even): int64 [E]."""
    return np.rint(np.asarray(rates, dtype=np.float64) * scale).astype(np.int64)


def total_variation(copies: np.ndarray, rates: np.ndarray, lengths: np.ndarray) -> float:
    """The total-variation distance between uniform draws from the repeated dataset and the
    sampler, over the source's frames: 1/2 sum_e L_e |c_e / sum_f c_f L_f - r_e / N|, with
    N = sum_e r_e L_e (every frame of an episode has the same probability under both)."""
    c = np.asarray(copies, dtype=np.float64)
    r = np.asarray(rates, dtype=np.float64)
    n = np.asarray(lengths, dtype=np.float64)
    total = float((c * n).sum())
    if total == 0:
        return 1.0
    return float(0.5 * (n * np.abs(c / total - r / (r * n).sum())).sum())


def choose_scale(
    rates: np.ndarray, lengths: np.ndarray, tolerance: float, largest: int = MAX_SCALE
) -> tuple[int, bool]:
    """The smallest whole scale in 1..``largest`` whose copies are within ``tolerance`` of the
    sampler, and whether it met the tolerance (else ``largest`` is returned)."""
    for s in range(1, largest + 1):
        if total_variation(episode_copies(rates, s), rates, lengths) <= tolerance:
            return s, True
    return largest, False


def episode_rates(
    meta: DatasetMeta, labels: LabelTable, cfg: ResampleConfig
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Per episode (in the order of ``meta.episodes``): the rate r_e of its frames relative to
    uniform and its length; and the sampler's temperature and effective share."""
    import torch

    from arfm.train.sampling import (
        advantage_probabilities,
        effective_share,
        temperature_for_share,
    )

    cols = read_columns(meta, ["task_index", "episode_index"])
    index = torch.from_numpy(cols["index"].copy())
    advantages = labels.advantages(index).double()
    if not torch.isfinite(advantages).all():
        raise ValueError(f"the labels of {meta.root} hold NaN or inf advantages")
    task = torch.from_numpy(cols["task_index"].astype(np.int64))
    episode = torch.from_numpy(cols["episode_index"].astype(np.int64))
    t = cfg.sampling_temperature
    if t == "auto":
        t = temperature_for_share(
            advantages, task, episode, cfg.sampling_target_share, unit="episode"
        )
    p = advantage_probabilities(advantages, task, episode, float(t), unit="episode")
    first = np.searchsorted(cols["index"], [ep.from_index for ep in meta.episodes])
    rates = p.numpy()[first] * len(p)
    lengths = np.array([ep.length for ep in meta.episodes], dtype=np.int64)
    return rates, lengths, float(t), effective_share(p)


def resample_dataset(
    source: str | Path, out: str | Path, cfg: ResampleConfig, progress: bool = True
) -> Resampled:
    """Write the dataset at ``source`` (labelled) with its episodes repeated by advantage to
    ``out``, which must not exist; what was done.

    Raises ValueError (before anything is written) for an ``out`` that exists, a source without
    valid labels (FileNotFoundError / StaleLabelsError, both naming `arfm label`), a scale so
    small that no episode gets a copy and, with scale auto, a tolerance no scale up to
    MAX_SCALE meets; OutputBusyError while another process writes ``out``.
    """
    from arfm.io import check_writable
    from arfm.locks import OutputLock

    source, out = Path(source), Path(out).expanduser().absolute()
    if out.exists() or out.is_symlink():
        raise ValueError(f"{out} exists already; remove it or choose another destination")
    check_writable(out.parent, "the resampled dataset")
    with OutputLock(out, "arfm resample", file=True):
        for stale in out.parent.glob(f".{out.name}.incomplete-*"):
            shutil.rmtree(stale, ignore_errors=True)
        if out.exists():  # written by a process that held the lock before this one
            raise ValueError(f"{out} exists already; remove it or choose another destination")
        return _resample(source, out, cfg, progress)


def _resample(source: Path, out: Path, cfg: ResampleConfig, progress: bool) -> Resampled:
    from tqdm.auto import tqdm

    meta = open_dataset(source)
    several = [ep.episode_index for ep in meta.episodes if len(ep.tasks) != 1]
    if several:
        raise DatasetError(
            f"{source}: episode {several[0]} has {len(meta.episode(several[0]).tasks)} tasks; "
            "arfm resample repeats episodes of one task each (the sampler keeps each task's share)"
        )
    labels = reindex.source_labels([source])  # read and validated once, for rates and copies
    rates, lengths, temperature, share = episode_rates(meta, LabelTable.from_table(*labels[0]), cfg)
    if cfg.scale == "auto":
        scale, met = choose_scale(rates, lengths, cfg.tolerance)
        if not met:
            off = total_variation(episode_copies(rates, scale), rates, lengths)
            raise ValueError(
                f"no scale up to {scale} comes within --tolerance {cfg.tolerance} of the sampler "
                f"({scale} is {off:.4f} from it, with {scale} times the frames); give a larger "
                "--tolerance, or --scale N to write that size anyway"
            )
    else:
        scale = float(cfg.scale)
    copies = episode_copies(rates, scale)
    if copies.sum() == 0:
        raise ValueError(f"scale {scale} gives no episode a copy; use a larger --scale")

    tmp = out.parent / f".{out.name}.incomplete-{os.getpid()}"  # cleared with the stale ones
    try:
        (tmp / "meta").mkdir(parents=True)
        info = read_json_object(source / "meta" / "info.json")
        with tqdm(
            total=int(copies.sum()), unit="ep", desc="resample", disable=not progress, leave=False
        ) as bar:
            plan, data_files = _write_data(meta, info, copies, tmp, bar.update)
        _write_episodes(source, plan, data_files, tmp)
        videos_copied = _place_videos(source, meta, tmp, cfg.videos)
        # tasks, statistics and whatever else LeRobot keeps there, as they are; info.json and
        # arfm's own records are written for the result below
        own = {"info.json", Path(COLLECTION_FILE).name, Path(RESAMPLE_FILE).name}
        for f in sorted((source / "meta").iterdir()):
            if f.is_file() and f.name not in own:
                shutil.copy2(f, tmp / "meta" / f.name)
        info.update(
            total_episodes=len(plan),
            total_frames=sum(p.length for p in plan),
            splits={"train": f"0:{len(plan)}"},
        )
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
        derived = open_dataset(tmp)
        collection = reindex.read_collection(source)
        if collection is not None:
            origin = {"resampled_from": str(source.resolve())}
            reindex.write_collection(tmp, derived, [source], [collection], plan, origin)
        reindex.write_labels(tmp, derived, labels, plan, "resampled_from")
        result = Resampled(
            source=str(source.resolve()),
            temperature=temperature,
            effective_share=share,
            scale=float(scale),
            total_variation=total_variation(copies, rates, lengths),
            source_episodes=len(meta.episodes),
            source_frames=meta.total_frames,
            episodes=len(plan),
            frames=derived.total_frames,
            left_out=int((copies == 0).sum()),
            copies={ep.episode_index: int(c) for ep, c in zip(meta.episodes, copies, strict=True)},
            videos_copied=videos_copied,
        )
        record = {**asdict(result), "config": asdict(cfg)}
        (tmp / RESAMPLE_FILE).write_text(json.dumps(record, indent=2) + "\n")
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return result


def _write_data(meta: DatasetMeta, info: dict, copies: np.ndarray, tmp: Path, advance):
    """The data files: each source episode's rows ``copies[e]`` times in a row, one row group
    per copy (arfm's reader finds an episode by the row groups' ``index`` statistics); the
    placement of every copy and, per new episode, its (chunk, file) indices."""
    chunk_size = int(info.get("chunks_size", 1000))
    limit_bytes = float(info.get("data_files_size_in_mb", 100)) * 1024 * 1024
    plan: list[Placed] = []
    files: list[tuple[int, int]] = []
    writer, number, rows, size = None, -1, 0, 0.0
    new_from = 0
    try:
        for ep, c in zip(meta.episodes, copies, strict=True):
            if c == 0:
                continue
            table = episode_rows(meta, ep)
            for _ in range(int(c)):
                if writer is None or rows >= ROWS_PER_DATA_FILE or size >= limit_bytes:
                    if writer is not None:
                        writer.close()
                    number += 1
                    chunk, file = divmod(number, chunk_size)
                    path = tmp / info["data_path"].format(chunk_index=chunk, file_index=file)
                    path.parent.mkdir(parents=True, exist_ok=True)
                    writer = pq.ParquetWriter(path, table.schema)
                    rows, size = 0, 0.0
                n = table.num_rows
                # data files of one dataset may order or type their columns apart (LeRobot's
                # aggregated datasets): each copy takes the schema of the file it goes into
                copy = _renumber(table, new_from, len(plan))
                copy = copy.select(writer.schema.names).cast(writer.schema)
                writer.write_table(copy, row_group_size=n)
                plan.append(
                    Placed(
                        source=0,
                        old_episode=ep.episode_index,
                        new_episode=len(plan),
                        old_from=ep.from_index,
                        new_from=new_from,
                        length=n,
                        task=ep.tasks[0],
                    )
                )
                files.append(divmod(number, chunk_size))
                new_from += n
                rows += n
                size += copy.nbytes
                advance()
    finally:
        if writer is not None:
            writer.close()
    return plan, files


def _renumber(table: pa.Table, new_from: int, new_episode: int) -> pa.Table:
    n = table.num_rows
    for name, values in (
        ("index", np.arange(new_from, new_from + n, dtype=np.int64)),
        ("episode_index", np.full(n, new_episode, dtype=np.int64)),
    ):
        i = table.column_names.index(name)
        field = table.schema.field(i)
        table = table.set_column(i, field, pa.array(values, field.type))
    return table


def _write_episodes(source: Path, plan: list[Placed], files, tmp: Path) -> None:
    """``meta/episodes``: each copy's row is its source episode's (tasks, length, statistics,
    video file and start time) with its own episode index, frame range and data file."""
    tables = [pq.read_table(p) for p in sorted((source / "meta" / "episodes").glob("*/*.parquet"))]
    # episode files may order their columns apart (LeRobot's aggregated datasets)
    rows = {
        int(r["episode_index"]): r
        for r in pa.concat_tables(tables, promote_options="default").to_pylist()
    }
    schema = pa.unify_schemas([t.schema for t in tables])
    out_rows = []
    for p, (chunk, file) in zip(plan, files, strict=True):
        row = dict(rows[p.old_episode])
        row.update(
            {
                "episode_index": p.new_episode,
                "dataset_from_index": p.new_from,
                "dataset_to_index": p.new_from + p.length,
                "data/chunk_index": chunk,
                "data/file_index": file,
            }
        )
        for key in ("meta/episodes/chunk_index", "meta/episodes/file_index"):
            if key in row:
                row[key] = 0
        out_rows.append(row)
    path = tmp / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    path.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(out_rows, schema=schema), path)


def _place_videos(source: Path, meta: DatasetMeta, tmp: Path, mode: str) -> int:
    """Hard-link (or copy) every video file the source's episodes use; how many were copied."""
    copied = 0
    for f in sorted({f for ep in meta.episodes for f in ep.video_files.values()}):
        src, dst = source / f, tmp / f
        dst.parent.mkdir(parents=True, exist_ok=True)
        if mode == "link":
            try:
                os.link(src, dst)
                continue
            except OSError:
                pass
        shutil.copy2(src, dst)
        copied += 1
    return copied
