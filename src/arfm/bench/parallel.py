"""Run a pipeline's independent stages side by side, each in its own process.

A small pi0_mini does not use a second CPU thread well: on the project's 2-core machine one
training alone steps at 21.5 steps/s with PyTorch's two threads and two trainings side by side
with one thread each at 31.6 steps/s together (``benchmarks/threads.py``). A pipeline with
several trainings and evaluations (``arfm demo``) therefore finishes sooner when it runs them
``jobs`` at a time with ``cores // jobs`` threads each than one after the other with every core.

:func:`run_tasks` takes the stages as :class:`Task` objects, each naming the tasks it waits for,
starts the first ready ones in list order in a pool of ``jobs`` spawned processes, and returns
each task's result. Each stage must be resumable and write its results atomically (every pipeline stage
is): a failure lets the stages already running finish, starts no new one and raises the first
error, so a re-run does only what is missing. With ``jobs = 1`` the tasks run in this process,
in list order. A job process ends itself within about a second of its parent's death (a parent
killed outright, e.g. by SIGTERM or SIGKILL, cannot stop its pool), so no orphaned stage goes on
writing results into a folder that a re-run, perhaps with other settings, has taken over.
``on_done`` is called in this process with the key of each task that has finished (e.g. to copy
its results somewhere safe while the others run).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Task:
    """One stage: ``fn(*args)`` (a module-level function, so that it can be sent to a process)
    once the tasks named in ``after`` have finished."""

    key: str
    fn: Callable[..., Any]
    args: tuple = ()
    after: tuple[str, ...] = field(default=())


def job_count(requested: int, n_tasks: int) -> int:
    """``requested`` (a --jobs option), or for 0 as many processes as cores, at most one per task
    that can run at once."""
    from arfm.threads import available_cores

    return requested or max(1, min(available_cores(), n_tasks))


def threads_per_job(jobs: int) -> int:
    from arfm.threads import available_cores

    return max(1, available_cores() // jobs)


def check_tasks(tasks: Sequence[Task]) -> None:
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ValueError(f"task keys must be unique, got {keys}")
    seen: set[str] = set()
    for t in tasks:  # dependencies point backwards: no cycle, every one runs
        missing = [k for k in t.after if k not in seen]
        if missing:
            raise ValueError(f"task {t.key!r} waits for {missing}, which are not listed before it")
        seen.add(t.key)


def _exit_with(parent: int, every_s: float = 0.5) -> None:
    """End this process once ``parent`` is no longer its parent (it died and this was adopted)."""
    while os.getppid() == parent:
        time.sleep(every_s)
    os._exit(1)


def _child_init(threads: int, quiet: bool, parent: int) -> None:
    threading.Thread(target=_exit_with, args=(parent,), daemon=True).start()
    # arfm.threads.choose_threads reads it, before PyTorch takes a thread per core
    os.environ["OMP_NUM_THREADS"] = str(threads)
    if quiet:  # the parent's bar says what runs and what finished
        from arfm.bench.stages import QUIET

        os.environ[QUIET] = "1"


def run_tasks(
    tasks: Sequence[Task], jobs: int, progress: bool = True, desc: str = "stages",
    on_done: Callable[[str], None] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Run every task once its ``after`` tasks are done, ``jobs`` at a time; their results by
    key. ``on_done(key)`` follows each task that finished without an error."""
    check_tasks(tasks)
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if jobs == 1 or not tasks:
        results = {}
        for t in tasks:
            results[t.key] = t.fn(*t.args)
            if on_done is not None:
                on_done(t.key)
        return results
    from tqdm.auto import tqdm

    done: dict[str, Any] = {}
    waiting = list(tasks)
    running: dict[cf.Future, Task] = {}
    begun: dict[str, float] = {}
    error: BaseException | None = None
    ctx = multiprocessing.get_context("spawn")
    bar = tqdm(total=len(tasks), desc=desc, unit="stage", disable=not progress)
    started = time.perf_counter()
    with cf.ProcessPoolExecutor(
        max_workers=jobs, mp_context=ctx, initializer=_child_init,
        initargs=(threads_per_job(jobs), progress, os.getpid()),
    ) as pool:  # fmt: skip
        while waiting or running:
            if error is None:
                for t in [t for t in waiting if all(k in done for k in t.after)]:
                    if len(running) == jobs:
                        break
                    waiting.remove(t)
                    running[pool.submit(t.fn, *t.args)] = t
                    begun[t.key] = time.perf_counter()
            if not running:
                break  # an error: nothing new starts
            bar.set_postfix_str(", ".join(t.key for t in running.values()))
            finished, _ = cf.wait(running, timeout=5.0, return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                t = running.pop(fut)
                try:
                    done[t.key] = fut.result()
                    outcome = "done"
                except BaseException as err:  # the first error is raised once the rest finish
                    error = error or err
                    outcome = f"failed ({type(err).__name__}: {err})"
                if on_done is not None and t.key in done:
                    on_done(t.key)
                minutes = (time.perf_counter() - begun[t.key]) / 60
                if progress:
                    bar.write(f"[arfm] {t.key}: {outcome}, {minutes:.1f} min")
                bar.update(1)
            bar.refresh()
    bar.close()
    if error is not None:
        raise error
    if progress:
        print(f"[arfm] {len(tasks)} {desc} in {jobs} processes: "
              f"{(time.perf_counter() - started) / 60:.1f} min", flush=True)  # fmt: skip
    return done
