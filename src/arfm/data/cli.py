"""``arfm resample``: a copy of a labelled dataset whose uniform frames are advantage sampling's
draws, for training loops that draw frames uniformly (``lerobot-train``)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field

from arfm import config
from arfm.data.config import ResampleConfig
from arfm.hub import DatasetSource


@dataclass(frozen=True)
class ResampleTarget:
    """Which dataset `arfm resample` reads and where it writes (how: ResampleConfig)."""

    dataset: DatasetSource = field(default_factory=DatasetSource)
    out: str = ""
    """Root folder of the new dataset (must not exist)."""
    progress: bool = True
    """Show a progress bar."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    config.add_arguments(
        parser, ResampleTarget, ResampleTarget(), required=("out",),
        aliases={"--dataset": "dataset.root", "--repo_id": "dataset.repo_id"},
    )  # fmt: skip
    config.add_arguments(parser, ResampleConfig, defaults=ResampleConfig())


def run(args: argparse.Namespace) -> int:
    """Write the resampled dataset; print what it holds and how close it follows the sampler."""
    from arfm.data.episodes import DatasetError
    from arfm.data.resample import resample_dataset
    from arfm.locks import OutputBusyError

    try:
        target = config.build(ResampleTarget, args)
        cfg = config.build(ResampleConfig, args)
        source = target.dataset.path()
        r = resample_dataset(source, target.out, cfg, progress=target.progress)
    except (DatasetError, FileNotFoundError, ValueError, OutputBusyError, OSError) as err:
        print(f"arfm resample: error: {err}", file=sys.stderr)
        return 2
    print(
        f"wrote {target.out}: {r.episodes} episodes, {r.frames} frames "
        f"(from {r.source_episodes} episodes, {r.source_frames} frames; scale {r.scale:g}; "
        f"{r.left_out} episodes left out: their rate rounds to no copy)"
    )
    print(
        f"sampler: T = {r.temperature:.3g}, drawing from {r.effective_share:.2f} of the frames; "
        f"uniform draws from the result are {r.total_variation:.3f} (total variation) from it"
    )
    if cfg.sampling_temperature == "auto":
        from arfm.train.sampling import share_shortfall

        shortfall = share_shortfall(
            r.effective_share, cfg.sampling_target_share, "--sampling_target_share"
        )
        if shortfall:
            print(f"arfm resample: note: {shortfall}", file=sys.stderr)
    if r.videos_copied:
        print(f"{r.videos_copied} video file(s) copied (they could not be hard-linked)")
    print(
        f"train on it as on any dataset, e.g. lerobot-train --dataset.root={target.out} "
        "--dataset.repo_id=local/NAME ... (docs/lerobot.md)"
    )
    return 0
