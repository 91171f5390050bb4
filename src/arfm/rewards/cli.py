"""``arfm label``: dense rewards, return-to-go and advantages for every frame of a dataset."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field

from arfm import config
from arfm.hub import DatasetSource
from arfm.rewards.config import LabelConfig


@dataclass(frozen=True)
class LabelSource:
    """Which dataset `arfm label` labels (how it labels: LabelConfig, the other options)."""

    dataset: DatasetSource = field(default_factory=DatasetSource)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    config.add_arguments(
        parser, LabelSource, LabelSource(),
        aliases={"--dataset": "dataset.root", "--repo_id": "dataset.repo_id"},
    )  # fmt: skip
    config.add_arguments(parser, LabelConfig, defaults=LabelConfig())


def run(args: argparse.Namespace) -> int:
    """Label the dataset, write its side table, summary and plots, print a short report."""
    from arfm.data.episodes import DatasetError
    from arfm.locks import OutputBusyError
    from arfm.rewards.labeller import label_dataset
    from arfm.rewards.profiles import ranking_figures

    def show_inputs(inputs) -> None:
        print("\n".join(inputs.describe()), flush=True)
        warning = inputs.warning()
        if warning:
            print(f"arfm label: {warning}", file=sys.stderr, flush=True)

    try:
        source = config.build(LabelSource, args).dataset
        root = source.path()
        cfg = config.apply_arguments(LabelConfig(), args)
        result = label_dataset(root, cfg, repo_id=source.repo_id or None, on_inputs=show_inputs)
    except (DatasetError, FileNotFoundError, ValueError, OutputBusyError) as err:
        print(f"arfm label: error: {err}", file=sys.stderr)
        return 2
    s = result.summary
    print(
        f"labelled {s['n_frames']} frames of {s['n_episodes']} episodes "
        f"({s['inputs']['layout']} layout) in {s['timing']['seconds']:.1f} s "
        f"({s['timing']['frames_per_s']:.0f} frames/s)"
    )
    print(f"components used ({len(s['components']['used'])}): {', '.join(s['components']['used'])}")
    missing = s["components"]["missing"]
    if missing:
        print(f"components left out ({len(missing)}, see the warning above): {', '.join(missing)}")
    for task, t in s["returns"]["per_task"].items():
        g = t["return"]
        sr = "n/a" if t["success_rate"] is None else f"{t['success_rate']:.2f}"
        print(
            f"  {task}: {t['n_episodes']} episodes, SR {sr}, G_0 {g['mean']:.4g} ± {g['std']:.3g}"
        )
    preset = s["preset"]
    if preset["name"] == "default":
        scales = ", ".join(f"{k} {v:.3g}" for k, v in preset["scales"].items())
        print(f"preset default: dataset scales {scales}")
        failure = preset["failure_cost"]
        if failure and failure["n_failed"]:
            print(
                f"  failure cost on {failure['n_failed']} failed episodes, mean {failure['mean']:.4g}"
            )
    else:
        print("preset paper: the reward table read literally")
    for name, path in result.paths.items():
        print(f"  {name}: {path}")
    r = s["ranking"]
    print("ranking of the episode mean standardised advantage (per task, then the mean):")
    for task, t in r["per_task"].items():
        print(f"  {task}: {ranking_figures(t)}")
    print(f"mean over tasks: {ranking_figures(r['mean'])}")
    for warning in s["warnings"]:
        print(f"arfm label: warning: {warning}", file=sys.stderr)
    return 0
