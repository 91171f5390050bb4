"""Atomic file writes: a file is written under a temporary name beside its target and renamed
into place, so a reader never sees a half-written file and an interrupted writer leaves the
previous version intact (checkpoints, labels, results, configs). And the check, before the work,
that a command will be able to write its outputs at all.

No write goes through a symbolic link: a link planted where arfm writes a file (a lock, a log, a
result) would otherwise make arfm overwrite whatever it points to, with arfm's permissions.
Targets that are links are refused with their name (:class:`SymlinkRefused`); files opened in
place (locks, logs) are opened with ``O_NOFOLLOW``.
"""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO


class SymlinkRefused(OSError):
    """arfm was asked to write a file whose path is a symbolic link."""


def refuse_symlink(path: str | Path) -> None:
    """Raise :class:`SymlinkRefused` when ``path`` itself is a symbolic link."""
    if Path(path).is_symlink():
        raise SymlinkRefused(
            errno.ELOOP,
            f"{path} is a symbolic link (to {os.readlink(path)}); arfm does not write through "
            "links: remove it or choose another output",
        )


def open_nofollow(path: str | Path, flags: int, mode: int = 0o644) -> int:
    """``os.open`` with ``O_NOFOLLOW``: a file descriptor, or :class:`SymlinkRefused`."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW, mode)
    except OSError as err:
        if err.errno == errno.ELOOP:
            refuse_symlink(path)
        raise


def open_text_nofollow(path: str | Path, append: bool) -> IO[str]:
    """A text file opened to append (or truncated and written), never through a link."""
    flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
    return os.fdopen(open_nofollow(path, flags), "a" if append else "w")


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (this one included)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> None:
    """Run ``write(tmp_path)``, then rename onto ``path``; on failure remove the temporary.

    ``path`` must not be a symbolic link; whatever sits at the temporary name (ours by its pid:
    a leftover, or a planted link) is removed first, so ``write`` creates a fresh file, and so are
    the temporaries of ``path`` that killed processes left."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    refuse_symlink(path)
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        pid = stale.name[len(path.name) + 2 : -len(".tmp")]
        if pid.isdigit() and not pid_alive(int(pid)):
            stale.unlink(missing_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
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


def read_json_object(path: str | Path) -> dict:
    """The JSON object that the file ``path`` holds; a ValueError naming the file where it is not
    valid JSON or holds another JSON value than an object (a damaged or foreign file)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(
            f"{path} is not valid JSON ({err}): the file is damaged; restore it from a copy, or "
            "write it again with the command that made it"
        ) from None
    if not isinstance(data, dict):
        raise ValueError(
            f"{path} holds a JSON {type(data).__name__}, not an object: it is damaged or not the "
            "file arfm wrote; restore it, or write it again with the command that made it"
        )
    return data


class OutputNotWritable(ValueError):
    """A command's output folder cannot be written; raised before the work starts."""


def refuse_file_in_path(folder: str | Path, what: str) -> None:
    """Raise :class:`OutputNotWritable` where ``folder``, or the nearest of its parents that
    exists, is a file: the folder could never be made there. Creates nothing."""
    folder = Path(folder)
    existing = next((p for p in (folder, *folder.parents) if os.path.lexists(p)), None)
    if existing is not None and not os.path.isdir(existing):
        raise OutputNotWritable(
            f"cannot write {what} into {folder}: {existing} is a file, not a folder; choose "
            "another output"
        )


def check_writable(folder: str | Path, what: str) -> None:
    """Raise :class:`OutputNotWritable` unless a file can be created in ``folder`` (made if
    missing). ``what`` says what would be written there, for the message."""
    folder = Path(folder)
    refuse_file_in_path(folder, what)
    probe = folder / f".arfm-write-check.{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.unlink(missing_ok=True)
        os.close(open_nofollow(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL))
        probe.unlink()
    except OSError as err:
        raise OutputNotWritable(
            f"cannot write {what} into {folder} ({err.strerror or err}): make it writable or "
            "choose another output"
        ) from None
