"""``arfm collect``: the command line of :func:`arfm.envs.collect.collect`.

arfm collect --suite SUITE --episodes_per_task N --out DIR [--image_size 64] [--workers 2]
             [--seed 0] [--overwrite] [--tasks a-v3,b-v3] [--profiles clean,noise_0.5]
             [--max_steps N] [--video]
"""

from __future__ import annotations

import argparse
import json
import sys

from arfm.config import field_docs
from arfm.data.episodes import COLLECTION_FILE
from arfm.envs.collect import CollectConfig
from arfm.envs.profiles import PROFILE_INDEX
from arfm.envs.suites import SUITES


def comma_list(text: str) -> tuple[str, ...]:
    """``"a,b"`` -> ``("a", "b")``, blanks dropped."""
    return tuple(item.strip() for item in text.split(",") if item.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    doc = field_docs(CollectConfig)
    defaults = CollectConfig(suite="tiny", out="unused")
    parser.add_argument(
        "--suite",
        required=True,
        metavar="SUITE",
        help=f"{doc['suite']} One of: {', '.join(SUITES)}.",
    )
    parser.add_argument(
        "--episodes_per_task",
        type=int,
        default=defaults.episodes_per_task,
        metavar="N",
        help=f"{doc['episodes_per_task']} Default {defaults.episodes_per_task}.",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help=doc["out"])
    parser.add_argument(
        "--image_size",
        type=int,
        default=defaults.image_size,
        metavar="S",
        help=f"{doc['image_size']} Default {defaults.image_size}.",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=defaults.workers,
        help=f"{doc['workers']} Default {defaults.workers}.",
    )
    parser.add_argument(
        "--seed", type=int, default=defaults.seed, help=f"{doc['seed']} Default {defaults.seed}."
    )
    parser.add_argument("--overwrite", action="store_true", help=doc["overwrite"])
    parser.add_argument(
        "--tasks", type=comma_list, default=None, metavar="T1,T2", help=doc["tasks"]
    )
    parser.add_argument(
        "--profiles",
        type=comma_list,
        default=None,
        metavar="P1,P2",
        help=f"{doc['profiles']} Profiles: {', '.join(PROFILE_INDEX)}.",
    )
    parser.add_argument("--max_steps", type=int, default=None, metavar="N", help=doc["max_steps"])
    parser.add_argument("--video", action="store_true", help=doc["video"])
    parser.add_argument(
        "--no_images", action="store_true", help="Write a state-only dataset (no cameras)."
    )
    parser.add_argument("--repo_id", default=None, help=doc["repo_id"])
    parser.add_argument("--no_progress", action="store_true", help="Hide the progress bar.")


def run(args: argparse.Namespace) -> int:
    from arfm.envs.collect import collect
    from arfm.locks import OutputBusyError

    try:
        config = CollectConfig(
            suite=args.suite,
            out=args.out,
            episodes_per_task=args.episodes_per_task,
            tasks=args.tasks,
            profiles=args.profiles,
            image_size=args.image_size,
            workers=args.workers,
            seed=args.seed,
            overwrite=args.overwrite,
            video=args.video,
            images=not args.no_images,
            max_steps=args.max_steps,
            repo_id=args.repo_id,
            progress=not args.no_progress,
        )
        out = collect(config)
    except (ValueError, FileExistsError, OutputBusyError) as err:
        print(f"arfm collect: error: {err}", file=sys.stderr)
        return 2
    meta = json.loads((out / COLLECTION_FILE).read_text())
    _print_summary(meta)
    print(f"wrote {out}")
    return 0


def _print_summary(meta: dict) -> None:
    """Success rate and mean length per corruption profile, and the collection speed."""
    rows: dict[str, list[dict]] = {}
    for episode in meta["episodes"]:
        rows.setdefault(episode["profile"], []).append(episode)
    print(f"{'profile':<15}{'episodes':>9}{'success':>9}{'mean length':>13}")
    for name, episodes in rows.items():
        sr = sum(e["success"] for e in episodes) / len(episodes)
        length = sum(e["length"] for e in episodes) / len(episodes)
        print(f"{name:<15}{len(episodes):>9}{sr:>9.2f}{length:>13.1f}")
    seconds = max(meta["collection_seconds"], 1e-9)
    print(
        f"{meta['total_episodes']} episodes, {meta['total_frames']} frames in {seconds:.1f} s "
        f"({meta['total_frames'] / seconds:.0f} frames/s, {meta['workers']} workers, "
        f"{meta['image_size']} px)"
    )
