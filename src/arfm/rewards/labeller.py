"""Label every frame of a LeRobotDataset: the dense reward, return-to-go and advantage (docs/rewards.md, docs/algorithm.md).

1. Inputs (:mod:`arfm.rewards.inputs`): the layout is detected from the dataset's keys
   (Meta-World as written by ``arfm collect``, LIBERO as ported to LeRobot) and gives the default
   camera and joint keys; any other dataset gets them from its features (camera names, action
   names); an ``auto`` gripper threshold is measured on the dataset's actions. A component whose
   input is missing is left out and reported, its weight is not given to the others; a run whose
   reward would see no observation (no camera, no joints) stops unless ``allow_missing``.
2. Labels (:mod:`arfm.rewards.compute`): each episode's components in parallel worker processes
   (spawn), the preset's dataset-wide steps (:mod:`arfm.rewards.presets`), r_t, G_t and R*.
3. Summary (:mod:`arfm.rewards.summary`): the record of the run and how the advantages rank.
4. Outputs in the dataset root (:mod:`arfm.rewards.outputs`, :mod:`arfm.rewards.plots`):
   ``arfm_labels.parquet``, ``arfm_labels.json`` (summary), ``arfm_plots/*.png``, each written
   atomically. Any bad input stops the run before anything is written.

Decisions: ``group = suite`` needs suite names from ``meta/arfm_collection.json`` and is an error
without them (treating it as ``all`` would silently change what the advantages compare). LIBERO's
LeRobot layout has no joint positions; its 8-dim ``observation.state`` (end-effector position,
axis-angle, gripper fingers) stands in for them, so the joint terms measure end-effector motion.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from arfm.data.episodes import DatasetMeta, open_dataset
from arfm.data.labels import LABELS_FILE, dataset_fingerprint
from arfm.io import check_writable
from arfm.locks import OutputLock
from arfm.rewards import compute, summary
from arfm.rewards.config import LabelConfig
from arfm.rewards.inputs import ResolvedInputs, resolve_inputs
from arfm.rewards.outputs import PLOTS_DIR, write_outputs
from arfm.rewards.profiles import load_collection

DEFAULT_CONFIG = LabelConfig()


@dataclass(frozen=True, eq=False)
class LabelResult:
    """What a labelling run produced."""

    table: pa.Table
    """The label table, one row per frame, ascending ``index``."""
    summary: dict
    """The JSON summary."""
    paths: Mapping[str, Path]
    """labels / summary / plot name -> file written."""


def label_dataset(
    root: str | Path,
    cfg: LabelConfig = DEFAULT_CONFIG,
    repo_id: str | None = None,
    on_inputs: Callable[[ResolvedInputs], None] | None = None,
) -> LabelResult:
    """Label every frame of the LeRobotDataset at ``root`` and write the outputs there.

    Everything that can be checked before the work starts (keys, the floor, the success file,
    episode lengths, suites) is checked first; a bad episode found while labelling stops the run
    before anything is written. ``on_inputs`` sees the resolved keys before the floor is checked
    (``arfm label`` prints them and the left-out components).
    """
    meta = open_dataset(root)  # a missing or broken dataset is reported as such, first
    check_writable(meta.root, LABELS_FILE)
    if cfg.plots:  # checked now, not after the labels are written
        check_writable(meta.root / PLOTS_DIR, "the label plots")
    with OutputLock(meta.root, "arfm label", file=True):
        return _label_dataset(meta, cfg, repo_id, on_inputs)


def _label_dataset(
    meta: DatasetMeta,
    cfg: LabelConfig,
    repo_id: str | None,
    on_inputs: Callable[[ResolvedInputs], None] | None,
) -> LabelResult:
    started = time.perf_counter()
    collection = load_collection(meta.root)
    inputs = resolve_inputs(meta, cfg, collection)
    if on_inputs is not None:
        on_inputs(inputs)
    compute.check_labellable(meta, inputs, cfg)
    suites = compute.episode_suites(meta, collection) if cfg.group == "suite" else None
    success = compute.recorded_success(meta, inputs, cfg, collection)
    labels = compute.label_frames(meta, inputs, cfg, success, suites)
    fingerprint = dataset_fingerprint(meta)
    scores = summary.episode_scores(meta, labels, collection)
    record = summary.build_summary(
        meta, cfg, repo_id, fingerprint, inputs, collection, suites, labels, scores
    )
    record["timing"] = summary.timing(started, labels.n_frames)
    paths = write_outputs(meta.root, cfg, fingerprint, inputs, labels, record, scores)
    return LabelResult(table=labels.table, summary=record, paths=paths)
