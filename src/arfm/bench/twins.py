"""A training that a bench's --out holds already is not trained again.

Protocols share some runs exactly: the continual protocol's first stage on k demonstrations of
one suite is the few-shot protocol's run at that k; the ablation's arm at the preset's λ is the
perturbation protocol's arfm. Before a bench trains a run from scratch, :func:`find_twin` looks
under ``OUT/runs`` for a *twin*: a finished run whose ``train_config.json`` is this run's but for
what a resume may change (:func:`arfm.train.resume.as_saved`: the run folder, the thread count,
where metrics go besides the log), with the same number of steps, trained to its last step, on a
dataset of the same content (the fingerprint its checkpoint recorded). The labels are not part
of that fingerprint; a bench keeps one labelling per suite under an --out (the label record of
:mod:`arfm.bench.stages`), so a twin under the same --out trained on the same labels.

:func:`link_twin` makes the new run folder from the twin's: its checkpoints hard-linked (a
checkpoint folder is never written again once it is there; a resumed run adds new ones), its
top-level files copied (a resumed run rewrites its log and configuration), and
:data:`TWIN_FILE` saying which run trained it, which the run's training summary and the report
repeat. Evaluations are not shared: each protocol evaluates its own folder.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from arfm.train.config import TrainConfig

TWIN_FILE = "trained_in.json"
"""In a linked run folder: ``{"run": the folder of the run that trained it}``."""


def find_twin(root: Path, config: TrainConfig) -> Path | None:
    """A finished run under ``root / "runs"`` trained exactly as ``config`` says (see the module
    docstring), other than ``config.run.out``; None where there is none."""
    return Finished(root).twin(config)


class Finished:
    """The run folders under ``root / "runs"``, their configurations read once, for looking up
    the twins of many configurations (a plan's)."""

    def __init__(self, root: Path) -> None:
        self.runs = Path(root) / "runs"
        self._saved: list[tuple[Path, TrainConfig]] | None = None

    def saved(self) -> list[tuple[Path, TrainConfig]]:
        """Every run folder with the configuration it saved, in a stable order."""
        if self._saved is None:
            self._saved = [(f, c) for f in _run_folders(self.runs) if (c := _saved(f)) is not None]
        return self._saved

    def twin(self, config: TrainConfig) -> Path | None:
        """The first finished run that ``config`` trains again (None: none)."""
        mine = Path(config.run.out).resolve()
        for folder, saved in self.saved():
            if folder.resolve() != mine and _is_twin(folder, saved, config):
                return folder
        return None


def _run_folders(runs: Path):
    """Every folder under ``runs`` that holds a run (its configuration and checkpoints), in a
    stable order, without descending into checkpoints."""
    from arfm.train.checkpoint import CHECKPOINTS, CONFIG_FILE

    for here, dirs, files in os.walk(runs):
        dirs[:] = sorted(d for d in dirs if d != CHECKPOINTS and not d.startswith("."))
        if CONFIG_FILE in files and os.path.isdir(os.path.join(here, CHECKPOINTS)):
            yield Path(here)


def _saved(folder: Path) -> TrainConfig | None:
    from arfm.train import checkpoint as ckpt_io

    try:
        return ckpt_io.load_config(folder / ckpt_io.CONFIG_FILE)
    except (OSError, ValueError, TypeError):
        return None  # not a configuration this version reads: not a twin


def _is_twin(folder: Path, saved: TrainConfig, config: TrainConfig) -> bool:
    from arfm.train import checkpoint as ckpt_io
    from arfm.train.errors import TrainingError
    from arfm.train.resume import as_saved

    if saved.run.steps != config.run.steps:
        return False
    # first without reading the checkpoint: the configuration, the dataset's folder aside
    same_folder = dataclasses.replace(
        config, data=dataclasses.replace(config.data, dataset=saved.data.dataset)
    )
    if as_saved(same_folder, saved, {}) != saved:
        return False
    try:
        ckpt = ckpt_io.resolve_checkpoint(folder)
        if ckpt_io.checkpoint_step(ckpt) != config.run.steps:
            return False  # still training, or cut short
        state = ckpt_io.load_training_state(ckpt)
        return as_saved(config, saved, state) == saved  # and the data: its content fingerprint
    except (FileNotFoundError, ValueError, TrainingError):
        return False  # no finished checkpoint, or the dataset changed since it trained


def link_twin(twin: Path, out: Path) -> None:
    """Make the run folder ``out`` from its twin's (see the module docstring). ``out`` must hold
    no checkpoint; a folder that a start cut short before its first checkpoint left is replaced,
    as a fresh training would overwrite it. The folder appears whole or not at all."""
    from arfm.io import atomic_write_json
    from arfm.train.checkpoint import CHECKPOINTS, has_last

    if has_last(out / CHECKPOINTS):
        raise ValueError(f"{out} holds a run already: it is not made from {twin}")
    tmp = out.parent / f".{out.name}.linking-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        for entry in sorted(twin.iterdir()):
            if entry.name == CHECKPOINTS:
                shutil.copytree(
                    entry, tmp / CHECKPOINTS, symlinks=True, copy_function=_link_or_copy,
                    ignore=shutil.ignore_patterns(".*"),  # a checkpoint being written
                )  # fmt: skip
            elif entry.is_file() and not entry.is_symlink() and entry.name != TWIN_FILE:
                shutil.copy2(entry, tmp / entry.name)
        origin = twin_of(twin) or str(twin)
        atomic_write_json(tmp / TWIN_FILE, {"run": origin})
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def twin_of(run: Path) -> str | None:
    """The folder of the run that trained the linked run ``run`` (None: ``run`` trained itself)."""
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        return str(json.loads((Path(run) / TWIN_FILE).read_text())["run"])
    return None


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed: a copy holds the same bytes
        shutil.copy2(src, dst)
