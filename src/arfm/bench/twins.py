"""A training that a bench's --out holds already is not trained again.

Protocols share some runs exactly: the continual protocol's first stage on k demonstrations of
one suite is the few-shot protocol's run at that k; the ablation's arm at the preset's λ is the
perturbation protocol's arfm. Before a bench trains a run from scratch into a folder that does
not exist yet (or is empty), :func:`find_twin` looks under ``OUT/runs`` for a *twin*: a run the
bench trained whose ``train_config.json`` is this run's but for what a resume may change
(:func:`arfm.train.resume.as_saved`: the run folder, the thread count, where metrics go besides
the log), with the same number of steps, checkpointed at that step, and whose :data:`RECORD`
says it trained on data of the same content (the dataset's fingerprint) with the same labels
(a digest of the label table), on a machine of the same kind (with or without a GPU, which
decides mixed precision). A run without that record (not trained by the bench, or trained
before it wrote one) is nobody's twin.

:func:`link_twin` makes the new run folder from the twin's, as training it to that step would
have: the checkpoints up to the step hard-linked (a checkpoint folder is never written again once
it is there; a resumed run adds new ones), ``last`` pointing at the step, the log cut at it and
the other top-level files copied (a resumed run rewrites them), this run's own configuration,
and :data:`TWIN_FILE` naming the run that trained it (relative to the --out), which the run's
training summary and the report repeat. Training into the folder later (a resume, a longer
run) removes that file: the run is then partly its own. Its evaluations are those of the
twin's checkpoint: :mod:`arfm.bench.scored` copies the twin's where the settings are the same.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.io import read_json_object

if TYPE_CHECKING:
    from arfm.train.config import TrainConfig

RECORD = "bench_training.json"
"""In a run folder the bench trained: ``machine`` (arfm.machine.describe), ``dataset`` (the
content fingerprint of the data it trained on) and ``labels`` (:func:`labels_digest`)."""
TWIN_FILE = "trained_in.json"
"""In a linked run folder: ``{"run": the run that trained it, relative to the --out}``."""


def labels_digest(dataset: str | Path) -> str | None:
    """SHA-256 of a dataset's label table (None: it has none)."""
    from arfm.data.labels import LABELS_FILE

    path = Path(dataset) / LABELS_FILE
    if not path.is_file():
        return None
    digest = hashlib.sha256()
    hash_file(digest, path)
    return "sha256:" + digest.hexdigest()


def hash_file(digest, path: Path) -> None:
    """Feed the bytes of the file ``path`` to the hashlib object ``digest``, a block at a time."""
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)


def write_record(run: Path, dataset_fingerprint: str, labels: str | None) -> None:
    """The :data:`RECORD` of a run the bench has just trained in this process."""
    from arfm.io import atomic_write_json
    from arfm.machine import describe

    record = {"machine": describe(), "dataset": dataset_fingerprint, "labels": labels}
    atomic_write_json(Path(run) / RECORD, record)


def read_record(run: Path) -> dict | None:
    with contextlib.suppress(OSError, ValueError):
        record = read_json_object(Path(run) / RECORD)
        return record if isinstance(record, dict) else None
    return None


def linkable(out: Path) -> bool:
    """Whether ``out`` may be made from a twin: it does not exist yet, or is an empty folder
    (a folder with anything in it, a start cut short among them, is trained as it is)."""
    return not os.path.lexists(out) or (out.is_dir() and not any(out.iterdir()))


def find_twin(root: Path, config: TrainConfig) -> Path | None:
    """A run under ``root / "runs"`` that trained exactly as ``config`` says (see the module
    docstring), other than ``config.run.out``; None where there is none, or where
    ``config.run.out`` is not :func:`linkable`."""
    return Finished(root).twin(config)


class Finished:
    """The run folders under ``root / "runs"`` with the bench's record, read once, for looking up
    the twins of many configurations (a plan's)."""

    def __init__(self, root: Path) -> None:
        self.runs = Path(root) / "runs"
        self._found: list[tuple[Path, dict, dict]] | None = None
        self._configs: dict[Path, TrainConfig | None] = {}
        self._inputs: dict[str, tuple] = {}

    def found(self) -> list[tuple[Path, dict, dict]]:
        """Every run folder with a record: (folder, its train_config.json as read, its record)."""
        from arfm.train.checkpoint import CONFIG_FILE

        if self._found is None:
            self._found = []
            for folder in _run_folders(self.runs):
                record = read_record(folder)
                if record is None:
                    continue
                with contextlib.suppress(OSError, ValueError):
                    raw = read_json_object(folder / CONFIG_FILE)
                    if isinstance(raw, dict):
                        self._found.append((folder, raw, record))
        return self._found

    def twin(self, config: TrainConfig) -> Path | None:
        """The first run that ``config`` would train again (None: none, or ``config``'s own
        folder is not :func:`linkable`: it is trained as it is)."""
        from arfm.train.build import resolve_paths

        if not linkable(Path(config.run.out)):
            return None
        try:
            resolved = resolve_paths(config)  # as a run saves it: its paths absolute
        except FileNotFoundError:
            return None
        mine = Path(config.run.out).resolve()
        for folder, raw, record in self.found():
            if folder.resolve() == mine or not _may_match(raw, config):
                continue
            saved = self._config(folder)
            if saved is None or not _same_config(saved, resolved):
                continue
            if _checkpointed_at(folder, config.run.steps) and self._same_inputs(record, config):
                return folder
        return None

    def _config(self, folder: Path) -> TrainConfig | None:
        if folder not in self._configs:
            from arfm.train import checkpoint as ckpt_io

            try:
                self._configs[folder] = ckpt_io.load_config(folder / ckpt_io.CONFIG_FILE)
            except (OSError, ValueError, TypeError):
                self._configs[folder] = None  # not a configuration this version reads
        return self._configs[folder]

    def _same_inputs(self, record: dict, config: TrainConfig) -> bool:
        """The same data, labels and kind of machine as the record's (computed once per
        dataset)."""
        dataset = str(config.data.dataset)
        if dataset not in self._inputs:
            from arfm.data.labels import dataset_fingerprint
            from arfm.machine import describe

            try:
                fingerprint = dataset_fingerprint(dataset)
            except (OSError, ValueError):
                fingerprint = None  # no dataset (yet): nothing is its twin
            self._inputs[dataset] = (fingerprint, labels_digest(dataset), bool(describe()["gpu"]))
        fingerprint, labels, gpu = self._inputs[dataset]
        machine = record.get("machine") or {}
        return (
            fingerprint is not None
            and record.get("dataset") == fingerprint
            and record.get("labels") == labels
            and bool(machine.get("gpu")) == gpu
        )


def _may_match(raw: dict, config: TrainConfig) -> bool:
    """A quick look at a saved configuration as read: the same method, seed and length (the
    full comparison is :func:`_same_config`)."""
    try:
        run, objective = raw["run"], raw["objective"]
        return (
            run["steps"] == config.run.steps
            and run["seed"] == config.run.seed
            and objective["method"] == config.objective.method
        )
    except (KeyError, TypeError):
        return False


def _run_folders(runs: Path):
    """Every folder under ``runs`` that holds a run (its configuration and checkpoints), in a
    stable order, without descending into checkpoints."""
    from arfm.train.checkpoint import CHECKPOINTS, CONFIG_FILE

    for here, dirs, files in os.walk(runs):
        dirs[:] = sorted(d for d in dirs if d != CHECKPOINTS and not d.startswith("."))
        if CONFIG_FILE in files and os.path.isdir(os.path.join(here, CHECKPOINTS)):
            yield Path(here)


def _same_config(saved: TrainConfig, config: TrainConfig) -> bool:
    """``config`` (its paths resolved as a run saves them) trains as ``saved`` did, to the same
    step; the dataset is compared by its content (the record), not its folder."""
    from arfm.train.resume import as_saved

    if saved.run.steps != config.run.steps:
        return False
    data = dataclasses.replace(config.data, dataset=saved.data.dataset)
    return as_saved(dataclasses.replace(config, data=data), saved, {}) == saved


def _checkpointed_at(folder: Path, steps: int) -> bool:
    """Whether the run's last checkpoint is at ``steps`` (its folder's name: no file is read)."""
    from arfm.train.checkpoint import checkpoint_step, resolve_checkpoint

    try:
        return checkpoint_step(resolve_checkpoint(folder)) == steps
    except (FileNotFoundError, ValueError):
        return False


def link_twin(twin: Path, out: Path, config: TrainConfig, root: Path) -> None:
    """Make the run folder ``out`` (:func:`linkable`) from its twin's as training it with
    ``config`` would have made it (see the module docstring). The folder appears whole or not
    at all; the twin is only read."""
    from arfm.io import atomic_write_json, pid_alive
    from arfm.train import checkpoint as ckpt_io
    from arfm.train.resume import cut_log

    if not linkable(out):
        raise ValueError(f"{out} is not empty: it is not made from {twin}")
    steps = config.run.steps
    for stale in out.parent.glob(f".{out.name}.linking-*"):  # left by a process that died
        pid = stale.name.rpartition("-")[2]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = out.parent / f".{out.name}.linking-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / ckpt_io.CHECKPOINTS).mkdir(parents=True)
    try:
        source = twin / ckpt_io.CHECKPOINTS
        for entry in sorted(source.iterdir()):
            if entry.name.isdigit() and entry.is_dir() and int(entry.name) <= steps:
                shutil.copytree(entry, tmp / ckpt_io.CHECKPOINTS / entry.name,
                                copy_function=_link_or_copy)  # fmt: skip
        os.symlink(ckpt_io.step_name(steps), tmp / ckpt_io.CHECKPOINTS / ckpt_io.LAST)
        for entry in sorted(twin.iterdir()):  # the log, diagnostics, the record; not locks
            own = entry.name in (ckpt_io.CONFIG_FILE, TWIN_FILE) or entry.name.startswith(".")
            if entry.is_file() and not entry.is_symlink() and not own:
                shutil.copy2(entry, tmp / entry.name)
        from arfm.train.build import resolve_paths

        ckpt_io.save_config(tmp / ckpt_io.CONFIG_FILE, resolve_paths(config))
        if (tmp / "train_log.jsonl").is_file():
            cut_log(tmp / "train_log.jsonl", steps)
        origin = twin_of(twin) or relative(twin, root)
        atomic_write_json(tmp / TWIN_FILE, {"run": origin})
        os.replace(tmp, out)  # onto nothing or an empty folder
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def twin_of(run: Path) -> str | None:
    """The run that trained the linked run ``run`` (None: ``run`` trained itself)."""
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        return str(read_json_object(Path(run) / TWIN_FILE)["run"])
    return None


def relative(path: Path, root: Path) -> str:
    """``path`` relative to the bench's --out ``root`` (as it is where it lies elsewhere)."""
    with contextlib.suppress(ValueError):
        return Path(path).resolve().relative_to(Path(root).resolve()).as_posix()
    return str(path)


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:  # another file system, or links not allowed: a copy holds the same bytes
        shutil.copy2(src, dst)
