"""A real second process holding an output lock, for the tests of arfm.locks' users."""

from __future__ import annotations

import contextlib
import subprocess
import sys

_HOLD = (
    "import sys, time; from arfm.locks import OutputLock; "
    "OutputLock(sys.argv[1], sys.argv[2], file=sys.argv[3] == '1').acquire(); "
    "print('held', flush=True); time.sleep(120)"
)


@contextlib.contextmanager
def held_by_another_process(out, command: str, file: bool = False):
    """Yield the pid of a process that holds ``out``'s lock; kill -9 it on exit."""
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(out), command, "1" if file else "0"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        yield holder.pid
    finally:
        holder.kill()
        holder.wait()
