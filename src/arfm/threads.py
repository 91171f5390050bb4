"""How many CPU threads an arfm process gives PyTorch, so that work sharing a machine does not
oversubscribe it.

PyTorch takes one intra-op thread per core by default, whatever else runs. On a 2-core machine a
training step beside a second training, or beside a 2-worker collection, then costs several
times its time alone (``benchmarks/threads.py`` measures it). arfm chooses instead:

    threads = max(1, cores - busy),   busy = max(runnable threads of others, threads claimed)

where the runnable threads are the kernel's count of tasks ready to run (``procs_running`` of
``/proc/stat``, the median of a few samples, less this process's own), and *claimed* counts the
threads that other live arfm processes on this machine took (each writes its choice to
``$TMPDIR/arfm-threads/<pid>`` and removes it when it ends; the file of a process that died is
ignored). The runnable count sees every other program as it is now (a load average would lag a
minute and count this process's own earlier work, e.g. the collection before a training); the
claims see arfm processes that hold cores while momentarily idle. An explicit number
(``--run.threads``, ``arfm eval --threads``) or ``OMP_NUM_THREADS`` in the environment wins.
Worker processes (collection, labelling, evaluation environments) use one thread each, and their
parent claims one core per worker.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import tempfile
from pathlib import Path

from arfm.io import atomic_write_text, pid_alive

CLAIMS = Path(tempfile.gettempdir()) / "arfm-threads"
_registered: set[Path] = set()


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def claimed_by_others() -> int:
    """Threads that other live arfm processes on this machine took."""
    total = 0
    with contextlib.suppress(OSError):
        for path in CLAIMS.iterdir():
            if not path.name.isdigit() or int(path.name) == os.getpid():
                continue
            if not pid_alive(int(path.name)):
                with contextlib.suppress(OSError):
                    path.unlink()
                continue
            with contextlib.suppress(OSError, ValueError):
                total += int(path.read_text() or 0)
    return total


def choose_threads(requested: int | None = None) -> int:
    """The number of threads to use (see the module docstring)."""
    if requested is not None:
        if requested < 1:
            raise ValueError(f"threads must be >= 1, got {requested}")
        return requested
    env = os.environ.get("OMP_NUM_THREADS", "").strip()
    if env.isdigit() and int(env) >= 1:
        return int(env)
    cores = available_cores()
    busy = max(running_others(), claimed_by_others())
    return max(1, min(cores, round(cores - busy)))


def running_others(samples: int = 5, interval_s: float = 0.02) -> float:
    """Threads of other processes ready to run now: the median of a few ``procs_running``
    samples, less this process's own one (the 1-minute load average where /proc is missing)."""
    import statistics
    import time

    counts = []
    for i in range(samples):
        try:
            with open("/proc/stat") as f:
                line = next(ln for ln in f if ln.startswith("procs_running"))
            counts.append(int(line.split()[1]) - 1)
        except (OSError, StopIteration, ValueError):
            return os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
        if i + 1 < samples:
            time.sleep(interval_s)
    return max(0.0, statistics.median(counts))


def configure_threads(requested: int | None = None) -> int:
    """Choose the count, give it to PyTorch and claim it for as long as this process lives."""
    import torch

    n = choose_threads(requested)
    torch.set_num_threads(n)
    claim(n)
    return n


def claim(n: int) -> None:
    """Tell other arfm processes that this one keeps ``n`` cores busy (its own threads, or its
    worker processes), until it ends."""
    with contextlib.suppress(OSError):
        CLAIMS.mkdir(parents=True, exist_ok=True)
        mine = CLAIMS / str(os.getpid())
        atomic_write_text(mine, str(n))  # never through a link planted in the shared folder
        if mine not in _registered:  # one removal at exit, however often the claim changes
            _registered.add(mine)
            atexit.register(_unclaim, mine)


def _unclaim(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def worker_threads() -> None:
    """In a worker process: one thread (the parent counted one core per worker)."""
    import torch

    torch.set_num_threads(1)
