"""What the labels' content fingerprint costs: `dataset_fingerprint` on a 100k-frame dataset.

    .venv/bin/python benchmarks/fingerprint.py [--frames 100000] [--out runs/fingerprint]

Writes (once) a LeRobotDataset v3.0-shaped dataset of ``--frames`` frames in 400-frame episodes
with the Meta-World layout and two cameras stored as ~1.5 KB of bytes each per frame (the size
of the 32 px PNGs of the bench datasets: about 3 KB per frame in all), then times the
fingerprint cold (a fresh process's first call; the files may sit in the page cache) and warm
(the per-process memo of an unchanged dataset), beside the size-only fingerprint of earlier
versions for reference. Also times the real datasets given with ``--datasets``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

EPISODE = 400
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [4]},
    "observation.environment_state": {"dtype": "float32", "shape": [39]},
    "action": {"dtype": "float32", "shape": [4]},
    "observation.images.corner": {"dtype": "image", "shape": [32, 32, 3]},
    "observation.images.gripperPOV": {"dtype": "image", "shape": [32, 32, 3]},
}


def build(root: Path, frames: int) -> Path:
    if (root / "meta" / "info.json").is_file():
        return root
    rng = np.random.default_rng(0)
    n_ep = frames // EPISODE
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    per_file = 100  # episodes per data file, as LeRobot's file-size limit would split them
    rows = []
    for f in range(0, n_ep, per_file):
        eps = range(f, min(n_ep, f + per_file))
        n = len(eps) * EPISODE
        start = f * EPISODE
        cols = {
            "index": np.arange(start, start + n),
            "episode_index": np.repeat(np.array(list(eps)), EPISODE),
            "frame_index": np.tile(np.arange(EPISODE), len(eps)),
            "task_index": np.repeat(np.array([e % 10 for e in eps]), EPISODE),
        }
        table = pa.table(cols)
        for key, dim in (
            ("observation.state", 4),
            ("observation.environment_state", 39),
            ("action", 4),
        ):
            values = rng.normal(size=(n, dim)).astype(np.float32)
            table = table.append_column(
                key, pa.array(list(values), type=pa.list_(pa.float32(), dim))
            )
        for cam in ("observation.images.corner", "observation.images.gripperPOV"):
            blobs = [rng.bytes(1500) for _ in range(n)]
            table = table.append_column(cam, pa.array(blobs, type=pa.binary()))
        pq.write_table(table, root / "data" / "chunk-000" / f"file-{f // per_file:03d}.parquet")
        for e in eps:
            rows.append({
                "episode_index": e, "length": EPISODE, "dataset_from_index": e * EPISODE,
                "dataset_to_index": (e + 1) * EPISODE, "data/chunk_index": 0,
                "data/file_index": f // per_file, "tasks": [f"task {e % 10}"],
            })  # fmt: skip
    pq.write_table(
        pa.Table.from_pylist(rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    )
    tasks = pa.table({"task": [f"task {i}" for i in range(10)], "task_index": list(range(10))})
    pq.write_table(tasks, root / "meta" / "tasks.parquet")
    info = {
        "codebase_version": "v3.0", "fps": 80, "total_frames": n_ep * EPISODE,
        "total_episodes": n_ep, "features": FEATURES,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
    }  # fmt: skip
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return root


def size_only(root: Path) -> str:
    files = sorted((root / "data").rglob("*.parquet"))
    return hashlib.sha256(
        json.dumps([[str(f), f.stat().st_size] for f in files]).encode()
    ).hexdigest()


def timed(root: Path) -> dict:
    from arfm.data.episodes import open_dataset
    from arfm.data.labels import _fingerprint, dataset_fingerprint

    _fingerprint.cache_clear()
    t0 = time.perf_counter()
    meta = open_dataset(root)
    t_open = time.perf_counter() - t0
    t0 = time.perf_counter()
    dataset_fingerprint(meta)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    dataset_fingerprint(meta)
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    size_only(root)
    sizes = time.perf_counter() - t0
    mb = sum(f.stat().st_size for f in (root / "data").rglob("*.parquet")) / 2**20
    return {"frames": meta.total_frames, "data_mb": mb, "open_s": t_open, "content_s": cold,
            "memo_s": warm, "size_only_s": sizes}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--out", default="runs/fingerprint")
    parser.add_argument("--datasets", default="", help="real dataset roots, comma-separated")
    args = parser.parse_args()
    roots = [build(Path(args.out) / f"synthetic-{args.frames}", args.frames)]
    roots += [Path(d) for d in args.datasets.split(",") if d.strip()]
    for root in roots:
        r = timed(root)
        print(
            f"{root}: {r['frames']} frames, {r['data_mb']:.0f} MB of data files: content "
            f"fingerprint {r['content_s']:.2f} s ({r['data_mb'] / r['content_s']:.0f} MB/s), "
            f"memoised {r['memo_s'] * 1e3:.1f} ms, size-only {r['size_only_s'] * 1e3:.1f} ms, "
            f"open_dataset {r['open_s'] * 1e3:.0f} ms"
        )


if __name__ == "__main__":
    main()
