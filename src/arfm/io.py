"""Atomic file writes: a file is written under a temporary name beside its target and renamed
into place, so a reader never sees a half-written file and an interrupted writer leaves the
previous version intact (checkpoints, labels, results, configs). And the check, before the work,
that a command will be able to write its outputs at all."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """Run ``write(tmp_path)``, then rename onto ``path``; on failure remove the temporary."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def atomic_write_json(path: str | Path, data) -> None:
    """``data`` as indented JSON (NaN and inf refused: they are not JSON)."""
    atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


class OutputNotWritable(ValueError):
    """A command's output folder cannot be written; raised before the work starts."""


def check_writable(folder: str | Path, what: str) -> None:
    """Raise :class:`OutputNotWritable` unless a file can be created in ``folder`` (made if
    missing). ``what`` says what would be written there, for the message."""
    folder = Path(folder)
    probe = folder / f".arfm-write-check.{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise OutputNotWritable(
            f"cannot write {what} into {folder} ({err.strerror or err}): make it writable or "
            "choose another output"
        ) from None
