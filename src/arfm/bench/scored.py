"""An evaluation that a bench's --out holds already is not played again.

A run linked from its twin (arfm.bench.twins) holds the twin's checkpoint, file for file, so a
second protocol that evaluates it with the same settings plays what the first one played: the
continual protocol's first stage on ``G20`` at sigma 0.1 is the few-shot protocol's ``METHOD-k20``
evaluation at that sigma. Every evaluation the bench plays says what it scored
(:data:`SCORED`): the digest of the policy's files (:func:`checkpoint_digest`), the seed the
policy samples with and the versions of the software that played it (:func:`software`). Before
playing an evaluation, :func:`arfm.bench.stages.evaluate_run` asks :class:`Scores` for an
evaluation under ``OUT/eval`` that was played (not copied) with the same digest, policy seed and
software, and whose runner settings are the asked ones but for the number of worker processes
(they only decide which process steps an environment); where there is one, it writes a copy of
it with :data:`COPIED_FROM` naming that evaluation (relative to the --out). The copy keeps the
played evaluation's ``eval/seconds``; the report counts copies apart from the evaluations'
compute. An evaluation without the record (played before it existed, or by ``arfm eval``) is
nobody's to copy, and so is a copy: moving away the evaluation that was played makes the next
one that asks play again.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench.twins import hash_file, relative
from arfm.io import read_json_object

if TYPE_CHECKING:
    from arfm.eval.config import RunnerConfig

SCORED = "scored"
"""In an evaluation the bench played: :func:`record`'s ``checkpoint`` (:func:`checkpoint_digest`),
``policy_seed`` and ``software`` (:func:`software`)."""
COPIED_FROM = "evaluated_in"
"""In an evaluation copied from another: that one's file, relative to the --out."""
NOT_SETTINGS = ("workers",)
"""Runner settings that do not change what an evaluation plays."""
NOT_EVALUATIONS = ("train_summary.json", "labels.json")
"""JSON files under ``OUT/eval`` that are not evaluations."""
PACKAGES = ("arfm", "torch", "mujoco", "metaworld")
"""The packages whose versions an evaluation records and a copy must share."""


@functools.cache
def software() -> dict[str, str | None]:
    """The installed versions of :data:`PACKAGES` (None: not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    found: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found


def checkpoint_digest(run: str | Path) -> str | None:
    """SHA-256 over the names and bytes of the files the policy of ``run``'s last checkpoint
    loads from (its pretrained folder; not the run configuration there, which names the run's
    own folder); None where the run has no checkpoint."""
    from arfm.train.checkpoint import CONFIG_FILE, resolve_checkpoint

    try:
        folder = resolve_checkpoint(run)
    except FileNotFoundError:
        return None
    digest = hashlib.sha256()
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.name != CONFIG_FILE)
    for path in files:
        name = path.relative_to(folder).as_posix().encode()
        digest.update(len(name).to_bytes(8, "little") + name)
        digest.update(path.stat().st_size.to_bytes(8, "little"))
        hash_file(digest, path)
    return "sha256:" + digest.hexdigest()


def record(digest: str | None, policy_seed: int) -> dict | None:
    """The :data:`SCORED` entry of an evaluation of a checkpoint played here (None: no
    digest)."""
    if digest is None:
        return None
    return {"checkpoint": digest, "policy_seed": policy_seed, "software": dict(software())}


def settings_key(config: dict | RunnerConfig) -> str:
    """The runner settings that decide what an evaluation plays, as one comparable text (a
    RunnerConfig, or an evaluation JSON's ``config``: read as a RunnerConfig, so that a field
    added since it was written counts at its default)."""
    from dataclasses import asdict

    from arfm.config import from_dict
    from arfm.eval.config import RunnerConfig

    if isinstance(config, dict):
        with contextlib.suppress(ValueError, TypeError):
            config = from_dict(RunnerConfig, config)
    if not isinstance(config, dict):
        config = asdict(config)
    kept = {k: v for k, v in config.items() if k not in NOT_SETTINGS}
    return json.dumps(kept, sort_keys=True)


def key(scored: dict, config: dict | RunnerConfig) -> tuple[str, str]:
    """What two evaluations must share for one to stand for the other: their :data:`SCORED`
    record and their runner settings."""
    return json.dumps(scored, sort_keys=True), settings_key(config)


class Scores:
    """The evaluations under ``root / "eval"`` that say what they scored, read once, for looking
    up many (a plan's, or a run's noise levels)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self._index: dict[tuple[str, str], Path] | None = None
        self._digests: dict[Path, str | None] = {}

    def index(self) -> dict[tuple[str, str], Path]:
        """:func:`key` -> the first evaluation played with it, in a stable order."""
        if self._index is None:
            self._index = {}
            for path in _evaluation_files(self.root / "eval"):
                result = _read(path)
                if result is not None and (found := _key(result)) is not None:
                    self._index.setdefault(found, path)
        return self._index

    def digest(self, run: str | Path) -> str | None:
        """:func:`checkpoint_digest` of ``run``, computed once per run folder."""
        folder = Path(run).resolve()
        if folder not in self._digests:
            self._digests[folder] = checkpoint_digest(folder)
        return self._digests[folder]

    def find(self, digest: str | None, policy_seed: int, config: RunnerConfig) -> Path | None:
        """An evaluation played of the checkpoint ``digest`` with the policy seed, the software
        here and the runner settings ``config`` (its noise level included); None: none."""
        wanted = _wanted(digest, policy_seed, config)
        return None if wanted is None else self.index().get(wanted)

    def copy(
        self, path: Path, digest: str | None, policy_seed: int, config: RunnerConfig
    ) -> Path | None:
        """Write the evaluation that :meth:`find` finds as ``path``'s (atomically), naming it
        (:data:`COPIED_FROM`); that evaluation's file. None, and nothing written, where there is
        none, or where it is no longer what the index read (moved away, rewritten since)."""
        from arfm.io import atomic_write_json

        wanted = _wanted(digest, policy_seed, config)
        source = None if wanted is None else self.index().get(wanted)
        if source is None:
            return None
        result = _read(source)
        if result is None or _key(result) != wanted:
            return None
        result[COPIED_FROM] = relative(source, self.root)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, result)
        return source


def copied_from(result: dict) -> str | None:
    """The evaluation that ``result`` (an evaluation JSON's content) copies; None: played."""
    origin = result.get(COPIED_FROM)
    return str(origin) if origin else None


def _wanted(digest: str | None, policy_seed: int, config: RunnerConfig) -> tuple[str, str] | None:
    """The :func:`key` an evaluation played here of the checkpoint ``digest`` would have (None:
    no digest)."""
    wanted = record(digest, policy_seed)
    return None if wanted is None else key(wanted, config)


def _key(result: dict) -> tuple[str, str] | None:
    """The :func:`key` of an evaluation JSON's content that was played and says what it scored
    (None: a copy, or no record)."""
    scored, config = result.get(SCORED), result.get("config")
    if copied_from(result) or not isinstance(scored, dict) or not isinstance(config, dict):
        return None
    try:
        return key(scored, config)
    except (TypeError, ValueError):
        return None


def _evaluation_files(folder: Path):
    """Every evaluation JSON under ``folder``, in a stable order."""
    for here, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".json") and name not in NOT_EVALUATIONS:
                yield Path(here) / name


def _read(path: Path) -> dict | None:
    with contextlib.suppress(OSError, ValueError):
        result = read_json_object(path)
        return result if isinstance(result, dict) else None
    return None
