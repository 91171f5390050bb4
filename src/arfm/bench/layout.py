"""Where a bench keeps its work under ``--out`` (docs/benchmark.md, "Outputs")::

    data/SUITE/                                    a suite's dataset, collected and labelled once
    data/stages/STAGE/                             continual: a stage's dataset merged from suites
    eval/SUITE/labels.json                         the label settings the suite's runs train on
    runs/SUITE/NAME/seedK/                         the run of a unit (NAME: its run folder's name)
    eval/SUITE/NAME/seedK/noiseS.json              its evaluation at sigma S
    eval/SUITE/NAME/seedK/train_summary.json       its training summary
    runs/continual/SEQUENCE/METHOD/seedK/stageI/   continual: stage I of a chain
    eval/continual/SEQUENCE/METHOD/seedK/stageI/SUITE.json   its evaluation on one suite
    eval/continual/SEQUENCE/METHOD/seedK/stageI/train_summary.json   its training summary

Every file a stage leaves marks it done, so a re-run does only what is missing; the tables are
rebuilt from the ``eval/`` files alone (``--report_only``, e.g. on a ``results/`` copy).
"""

from __future__ import annotations

from pathlib import Path

CONTINUAL = "continual"
"""The folder under ``runs/`` and ``eval/`` that holds the continual protocol's chains."""


def data_dir(root: Path, suite: str) -> Path:
    return root / "data" / suite


def merged_dir(root: Path, stage: str) -> Path:
    """A continual stage's dataset merged from several suites (``stage``: its text, G1+O1)."""
    return root / "data" / "stages" / stage


def suite_eval_dir(root: Path, suite: str) -> Path:
    """A suite's evaluations and its label record (``stages.label_suite``)."""
    return root / "eval" / suite


def run_dir(root: Path, suite: str, name: str, seed: int) -> Path:
    return root / "runs" / suite / name / f"seed{seed}"


def eval_path(root: Path, suite: str, name: str, seed: int, sigma: float) -> Path:
    return suite_eval_dir(root, suite) / name / f"seed{seed}" / f"noise{sigma:g}.json"


def summary_path(root: Path, suite: str, name: str, seed: int) -> Path:
    return suite_eval_dir(root, suite) / name / f"seed{seed}" / "train_summary.json"


def chains_eval_dir(root: Path) -> Path:
    """Every evaluation of the continual protocol."""
    return root / "eval" / CONTINUAL


def stage_run_dir(root: Path, sequence: str, method: str, seed: int, i: int) -> Path:
    """Stage ``i`` (from 0) of a chain; ``sequence``: the sequence's folder name."""
    return root / "runs" / CONTINUAL / sequence / method / f"seed{seed}" / f"stage{i + 1}"


def stage_eval_path(root: Path, sequence: str, method: str, seed: int, i: int, suite: str) -> Path:
    """The evaluation of stage ``i`` (from 0) of a chain on one suite."""
    chain = chains_eval_dir(root) / sequence / method / f"seed{seed}"
    return chain / f"stage{i + 1}" / f"{suite}.json"


def stage_summary_path(root: Path, sequence: str, method: str, seed: int, i: int) -> Path:
    """The training summary of stage ``i`` (from 0) of a chain."""
    chain = chains_eval_dir(root) / sequence / method / f"seed{seed}"
    return chain / f"stage{i + 1}" / "train_summary.json"
