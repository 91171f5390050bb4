"""One writer per output: an exclusive lock that a second writer meets with a clear error.

    with OutputLock(out, "arfm train"):      # OUT/.arfm.lock
        ...                                  # write OUT's files

The lock is ``fcntl.flock`` on ``OUT/.arfm.lock`` (for an output that a command creates by
renaming a finished folder into place, a dataset, ``.NAME.lock`` beside it). The file holds the
holder's pid, host, command and start time, which is what a refused writer is told. The kernel
releases the lock when the holding process ends, however it ends, so a crashed or killed holder
never leaves it stuck (its file stays until the next holder takes it over); a holder that ends
normally removes the file. Acquiring checks that the locked file is still the one at the path,
so removing it cannot let two writers in. Inside one process the lock is re-entrant per path.
A lock path that is a symbolic link is refused (:class:`arfm.io.SymlinkRefused`), never written
through.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from pathlib import Path

from arfm.io import open_nofollow

LOCK_FILE = ".arfm.lock"


class OutputBusyError(RuntimeError):
    """Another process is writing the same output; the message names it."""


_held: dict[str, tuple[int, int]] = {}  # resolved lock path -> (fd, depth), this process


def lock_path(out: str | Path, file: bool = False) -> Path:
    """Where the lock of ``out`` lives: ``OUT/.arfm.lock``, or ``.FILE.lock`` beside a file."""
    out = Path(out)
    return out.with_name(f".{out.name}.lock") if file else out / LOCK_FILE


def describe(path: Path) -> str:
    """The holder recorded in a lock file, in words."""
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        info = {}
    if not info:
        return "another process"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info.get("started", 0)))
    return (
        f"`{info.get('command', '?')}` (pid {info.get('pid', '?')} on {info.get('host', '?')}, "
        f"since {since})"
    )


class OutputLock:
    """Exclusive lock on an output folder or file (see the module docstring)."""

    def __init__(self, out: str | Path, command: str, file: bool = False) -> None:
        self.out = Path(out)
        self.path = lock_path(self.out, file)
        self.command = command
        self._key: str | None = None

    def acquire(self) -> OutputLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        key = str(self.path.resolve())
        if key in _held:
            fd, depth = _held[key]
            _held[key] = (fd, depth + 1)
            self._key = key
            return self
        while True:
            fd = open_nofollow(self.path, os.O_RDWR | os.O_CREAT)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise OutputBusyError(
                    f"{self.out} is being written by {describe(self.path)}: wait for it to "
                    "finish, or choose another output folder"
                ) from None
            try:
                if os.stat(self.path).st_ino == os.fstat(fd).st_ino:
                    break  # the file at the path is the one locked
            except FileNotFoundError:
                pass
            os.close(fd)  # its holder removed it meanwhile: lock the new one
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": self.command,
            "started": time.time(),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        _held[key] = (fd, 1)
        self._key = key
        return self

    def release(self) -> None:
        if self._key is None:
            return
        fd, depth = _held[self._key]
        if depth > 1:
            _held[self._key] = (fd, depth - 1)
        else:
            del _held[self._key]
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)  # still locked: a waiting writer re-checks the inode
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
        self._key = None

    def __enter__(self) -> OutputLock:
        return self if self._key is not None else self.acquire()  # acquired before: as it is

    def __exit__(self, *exc) -> None:
        self.release()
