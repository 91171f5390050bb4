"""The files a labelling run writes into the dataset root, each atomically: the label table
``arfm_labels.parquet`` with the metadata that validates it, the summary ``arfm_labels.json``
(JSON has no NaN or inf: they are written as null) and the plots in ``arfm_plots/``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from arfm import __version__
from arfm.config import to_dict
from arfm.data.labels import write_labels, write_summary
from arfm.rewards.components import WEIGHTS
from arfm.rewards.compute import FrameLabels
from arfm.rewards.config import LabelConfig
from arfm.rewards.inputs import ResolvedInputs
from arfm.rewards.summary import EpisodeScores

PLOTS_DIR = "arfm_plots"


def write_outputs(
    root: Path,
    cfg: LabelConfig,
    fingerprint: str,
    inputs: ResolvedInputs,
    labels: FrameLabels,
    summary: Mapping,
    scores: EpisodeScores,
) -> dict[str, Path]:
    """Write the labels, the summary and (``cfg.plots``) the plots into ``root``: name -> file."""
    paths = {
        "labels": write_labels(root, labels.table, label_metadata(cfg, fingerprint, inputs, labels))
    }
    paths["summary"] = write_summary(root, json_safe(summary))
    if cfg.plots:
        from arfm.rewards import plots  # matplotlib, only when plotting

        paths.update(plots.write_plots(root / PLOTS_DIR, labels, scores, cfg.plot_episodes))
    return paths


def label_metadata(
    cfg: LabelConfig, fingerprint: str, inputs: ResolvedInputs, labels: FrameLabels
) -> dict:
    """What the label table records of its making (read back to validate it)."""
    return {
        "arfm_version": __version__,
        "fingerprint": fingerprint,
        "n_frames": labels.n_frames,
        "components": labels.used,
        "weights": {c: WEIGHTS[c] for c in labels.used},
        "inputs": inputs.as_dict(),
        "config": to_dict(cfg),
    }


def json_safe(x):
    """NaN and inf (JSON has neither) as None, recursively."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x
