"""An evaluation that a bench's --out holds already is not played again.

A run linked from its twin (arfm.bench.twins) holds the twin's checkpoint, file for file, so a
second protocol that evaluates it with the same settings plays what the first one played: the
continual protocol's first stage on ``G20`` at sigma 0.1 is the few-shot protocol's ``METHOD-k20``
evaluation at that sigma. Every evaluation JSON the bench writes says what it scored
(:data:`SCORED`): the digest of the policy's files (:func:`checkpoint_digest`) and the seed the
policy samples with. Before playing an evaluation, :func:`arfm.bench.stages.evaluate_run` asks
:class:`Scores` for an evaluation under ``OUT/eval`` of the same digest and policy seed whose
runner settings are the asked ones but for the number of worker processes (they only decide
which process steps an environment); where there is one, it writes a copy of it with
:data:`COPIED_FROM` naming the evaluation that was played (relative to the --out). The copy keeps
the played evaluation's ``eval/seconds``; the report counts copies apart from the evaluations'
compute. An evaluation without the record (written before it existed) is nobody's to copy.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench.twins import relative

if TYPE_CHECKING:
    from arfm.eval.config import RunnerConfig

SCORED = "scored"
"""In an evaluation JSON the bench wrote: ``{"checkpoint": checkpoint_digest, "policy_seed": s}``."""
COPIED_FROM = "evaluated_in"
"""In an evaluation copied from another: that one's file, relative to the --out."""
NOT_SETTINGS = ("workers",)
"""Runner settings that do not change what an evaluation plays."""
NOT_EVALUATIONS = ("train_summary.json", "labels.json")
"""JSON files under ``OUT/eval`` that are not evaluations."""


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
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
    return "sha256:" + digest.hexdigest()


def record(digest: str | None, policy_seed: int) -> dict | None:
    """The :data:`SCORED` entry of an evaluation of a checkpoint (None: no digest)."""
    return None if digest is None else {"checkpoint": digest, "policy_seed": policy_seed}


def settings_key(config: dict | RunnerConfig) -> str:
    """The runner settings that decide what an evaluation plays, as one comparable text (a
    RunnerConfig, or an evaluation JSON's ``config``)."""
    if not isinstance(config, dict):
        from dataclasses import asdict

        config = asdict(config)
    kept = {k: v for k, v in config.items() if k not in NOT_SETTINGS}
    return json.dumps(kept, sort_keys=True)


class Scores:
    """The evaluations under ``root / "eval"`` that say what they scored, read once, for looking
    up many (a plan's, or a run's noise levels)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self._index: dict[tuple[str, int, str], Path] | None = None

    def index(self) -> dict[tuple[str, int, str], Path]:
        """(checkpoint digest, policy seed, settings_key) -> the first evaluation of them,
        in a stable order (an evaluation that was played before any copy of it)."""
        if self._index is None:
            self._index = {}
            copies = {}
            for path in _evaluation_files(self.root / "eval"):
                result = _read(path)
                scored = result.get(SCORED) if result else None
                if not isinstance(scored, dict) or not isinstance(result.get("config"), dict):
                    continue
                with contextlib.suppress(KeyError, TypeError):
                    key = (
                        scored["checkpoint"],
                        scored["policy_seed"],
                        settings_key(result["config"]),
                    )
                    (copies if COPIED_FROM in result else self._index).setdefault(key, path)
            for key, path in copies.items():
                self._index.setdefault(key, path)
        return self._index

    def find(self, digest: str | None, policy_seed: int, config: RunnerConfig) -> Path | None:
        """An evaluation of the checkpoint ``digest`` with the policy seed and the runner
        settings ``config`` (its noise level included); None where there is none."""
        if digest is None:
            return None
        return self.index().get((digest, policy_seed, settings_key(config)))

    def copy(self, source: Path, path: Path) -> dict:
        """Write the evaluation ``source`` as ``path``'s (atomically), naming where it was
        played (:data:`COPIED_FROM`); the copy's content."""
        from arfm.io import atomic_write_json

        result = _read(source)
        if result is None:
            raise FileNotFoundError(f"{source} is gone or unreadable: evaluate again")
        result[COPIED_FROM] = result.get(COPIED_FROM) or relative(source, self.root)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, result)
        return result


def copied_from(result: dict) -> str | None:
    """The evaluation that ``result`` (an evaluation JSON's content) copies; None: played."""
    origin = result.get(COPIED_FROM)
    return str(origin) if origin else None


def _evaluation_files(folder: Path):
    """Every evaluation JSON under ``folder``, in a stable order."""
    for here, dirs, files in os.walk(folder):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".json") and name not in NOT_EVALUATIONS:
                yield Path(here) / name


def _read(path: Path) -> dict | None:
    with contextlib.suppress(OSError, ValueError):
        result = json.loads(path.read_text())
        return result if isinstance(result, dict) else None
    return None
