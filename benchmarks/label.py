"""Throughput of ``arfm label``: labelled frames/s with two 64-px cameras, 1 and 2 workers, one run.

    .venv/bin/python benchmarks/label.py [--dataset DIR] [--episodes 24] [--length 100] [--size 64]
        [--image_sizes 0,128,96,64 [--repeats 2]]

Without ``--dataset`` it writes a synthetic Meta-World-shaped LeRobotDataset (two cameras of
``--size`` px stored as PNG in parquet, 7 joints, 4-dim actions, 80 fps) into a temporary folder;
with one, it labels a temporary copy (labelling writes into the dataset's root). Printed side by
side, on the same data:

1. reading the frames: LeRobot's ``__getitem__`` (one frame per call) vs arfm's bulk episode
   reader (``arfm.data.episodes.read_episode``), images decoded in both;
2. the whole labelling run (read, components, RTG, advantages, table and summary; no plots)
   with 1 worker (in process) and with 2 worker processes: wall-clock frames/s, and the CPU
   time per frame of this process and its workers together (on a shared machine the wall
   clock depends on the load, the CPU time much less);
3. with ``--image_sizes``: the whole run with ``--size_workers`` workers (2) at each
   ``--reward.image_size`` (0 = native), the sizes taken in turn ``--repeats`` times (alternating order, so a change of load
   hits them alike) and the best run of each kept; frames/s relative to native side by side.
   How the default ``image_size`` was chosen (docs/rewards.md): ``--size 256 --episodes 12``.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("HF_HUB_OFFLINE", "1")
REPO_ID = "arfm/bench"


def synthetic_dataset(root: Path, episodes: int, length: int, size: int) -> Path:
    """Episodes of a textured scene with a moving square, seen by two cameras."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(0)
    cams = ("observation.images.corner", "observation.images.gripperPOV")
    image = {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    features = {cam: image for cam in cams}
    features |= {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "observation.joints": {"dtype": "float32", "shape": (7,), "names": None},
        "action": {"dtype": "float32", "shape": (4,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create(REPO_ID, fps=80, features=features, root=root, use_videos=False)
    block = max(2, size // 16)
    for e in range(episodes):
        textures = {
            cam: np.kron(
                rng.integers(0, 256, (size // block + 1, size // block + 1, 3), dtype=np.uint8),
                np.ones((block, block, 1), np.uint8),
            )[:size, :size]
            for cam in cams
        }
        joints = np.cumsum(rng.normal(0, 0.01, (length, 7)), axis=0).astype(np.float32)
        for t in range(length):
            frame = {"task": f"task {e % 4}"}
            x = (size * 3 // 4) * t // max(1, length - 1)
            for cam in cams:
                img = textures[cam].copy()
                img[size // 3 : size // 3 + size // 4, x : x + size // 4] = (250, 240, 30)
                frame[cam] = img
            action = rng.uniform(-1, 1, 4).astype(np.float32)
            action[3] = 1.0 if t >= length // 2 else -1.0
            frame |= {
                "observation.state": np.r_[joints[t, :3], action[3]].astype(np.float32),
                "observation.joints": joints[t],
                "action": action,
                "next.success": np.array([t == length - 1 and e % 3 != 0]),
            }
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


def label_dataset(root: Path, cfg) -> None:
    from arfm.rewards.labeller import label_dataset as label

    label(root, cfg)


def cpu_seconds() -> float:
    """User + system CPU time of this process and of its reaped children (the pool workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def time_reading(root: Path, n_episodes: int) -> tuple[float, float, int]:
    """Seconds to read ``n_episodes`` episodes item by item (LeRobot) and in bulk (arfm)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from arfm.data.episodes import open_dataset, read_episode

    meta = open_dataset(root)
    episodes = meta.episodes[:n_episodes]
    keys = [*meta.camera_keys, "action", "observation.state"]
    ds = LeRobotDataset(REPO_ID, root=root)  # read offline from root; the id is a label
    t0 = time.perf_counter()
    for ep in episodes:
        for i in range(ep.from_index, ep.to_index):
            ds[i]
    item_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for ep in episodes:
        read_episode(meta, ep.episode_index, keys)
    bulk_s = time.perf_counter() - t0
    return item_s, bulk_s, sum(ep.length for ep in episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", type=Path, default=None, help="dataset to copy and label")
    parser.add_argument("--episodes", type=int, default=24, help="synthetic episodes")
    parser.add_argument("--length", type=int, default=100, help="frames per synthetic episode")
    parser.add_argument("--size", type=int, default=64, help="synthetic image side (px)")
    parser.add_argument("--read_episodes", type=int, default=4, help="episodes of the read test")
    parser.add_argument(
        "--image_sizes",
        default=None,
        help="comma-separated --reward.image_size values to compare with 2 workers (0 = native)",
    )
    parser.add_argument("--repeats", type=int, default=2, help="rounds of the image-size test")
    parser.add_argument(
        "--size_workers", type=int, default=2, help="workers of the image-size test"
    )
    args = parser.parse_args()

    from arfm.data.episodes import open_dataset
    from arfm.rewards.config import LabelConfig

    with tempfile.TemporaryDirectory(prefix="arfm-bench-label-") as tmp:
        root = Path(tmp) / "ds"
        t0 = time.perf_counter()
        if args.dataset is None:
            synthetic_dataset(root, args.episodes, args.length, args.size)
            made = f"synthetic, written in {time.perf_counter() - t0:.1f} s"
        else:
            shutil.copytree(args.dataset, root)
            made = f"copy of {args.dataset}"
        meta = open_dataset(root)
        shapes = {k: tuple(meta.features[k]["shape"]) for k in meta.camera_keys}
        print(f"dataset: {meta.total_frames} frames, {len(meta.episodes)} episodes ({made})")
        print(f"cameras: {shapes}; fps {meta.fps:g}; CPUs {os.cpu_count()}")

        item_s, bulk_s, n = time_reading(root, args.read_episodes)
        print(f"\n1. reading {n} frames with their images decoded")
        print(f"   LeRobotDataset.__getitem__  {n / item_s:9.0f} frames/s")
        print(
            f"   arfm read_episode (bulk)    {n / bulk_s:9.0f} frames/s   ({item_s / bulk_s:.1f}x)"
        )

        print("\n2. arfm label, whole run (no plots)")
        rates = {}
        for workers in (1, 2):
            cfg = LabelConfig(workers=workers, progress=False, plots=False)
            t0, c0 = time.perf_counter(), cpu_seconds()
            label_dataset(root, cfg)
            rates[workers] = meta.total_frames / (time.perf_counter() - t0)
            cpu_ms = (cpu_seconds() - c0) / meta.total_frames * 1e3
            name = f"{workers} worker{'s' if workers > 1 else ''}"
            print(f"   {name:<9} {rates[workers]:9.0f} frames/s   {cpu_ms:6.2f} CPU ms/frame")
        print(f"   speed-up 2 vs 1 workers: {rates[2] / rates[1]:.2f}x")

        if args.image_sizes:
            sizes = [int(x) for x in args.image_sizes.split(",") if x.strip()]
            compare_image_sizes(root, meta.total_frames, sizes, args.repeats, args.size_workers)


def compare_image_sizes(
    root: Path, n_frames: int, sizes: list[int], repeats: int, workers: int
) -> None:
    """Section 3: the whole run at each image size, best of ``repeats`` rounds."""
    from dataclasses import replace

    from arfm.rewards.config import LabelConfig, RewardConfig

    print(
        f"\n3. arfm label, {workers} worker(s), by --reward.image_size (best of {repeats} rounds)"
    )
    rates: dict[int, float] = {}
    cpu: dict[int, float] = {}
    for r in range(repeats):
        for size in sizes if r % 2 == 0 else sizes[::-1]:
            cfg = LabelConfig(workers=workers, progress=False, plots=False)
            cfg = replace(cfg, reward=RewardConfig(image_size=size))
            t0, c0 = time.perf_counter(), cpu_seconds()
            label_dataset(root, cfg)
            rate = n_frames / (time.perf_counter() - t0)
            cpu_ms = (cpu_seconds() - c0) / n_frames * 1e3
            rates[size] = max(rates.get(size, 0.0), rate)
            cpu[size] = min(cpu.get(size, math.inf), cpu_ms)
    base = rates.get(0, rates[sizes[0]])
    # Episodes are labelled independently, so n free cores label n / (CPU time per frame).
    print("   size       frames/s   vs native   CPU ms/frame   2 free cores at that CPU time")
    for size in sizes:
        name = "native" if size == 0 else f"{size} px"
        print(
            f"   {name:<9} {rates[size]:9.0f}   {rates[size] / base:8.2f}x   {cpu[size]:12.2f}"
            f"   {2000 / cpu[size]:9.0f} frames/s"
        )


if __name__ == "__main__":
    main()
